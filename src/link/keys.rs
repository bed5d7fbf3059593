//! Mission keys: one certificate authority per mission (`ca.pem`, `ca.key`) and one certificate
//! per robot (`robot-<id>.pem` / `.key`, common name `robot-<id>`) and per station
//! (`station-<name>.pem` / `.key`), all in one directory. The certificates are what mutual TLS
//! checks and what the access-control rules of [`super::secure`] are keyed on (their common
//! names).
//!
//! Certificates are made with `rcgen` (ECDSA P-256, signed with *ring*), read back with
//! `x509-parser` and checked with `webpki` (the verifier rustls itself uses): no cryptography is
//! done here by hand. Private keys are written readable by the owner only (0600) and nothing is
//! ever overwritten.

use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose, SerialNumber,
};
use rustls_pki_types::{CertificateDer, UnixTime};

use super::protocol::validate_robot_id;

/// The mission CA's certificate, inside the keys directory.
pub const CA_CERT_FILE: &str = "ca.pem";
/// The mission CA's private key: only `keys add` needs it, keep it off the robots.
pub const CA_KEY_FILE: &str = "ca.key";
/// Default lifetime of the mission CA, days.
pub const DEFAULT_CA_DAYS: u32 = 3650;
/// Default lifetime of a robot or station certificate, days.
pub const DEFAULT_IDENTITY_DAYS: u32 = 365;
/// Longest lifetime accepted for any certificate, days (about 30 years).
pub const MAX_DAYS: u32 = 11_000;
/// Common-name prefix of robots.
pub const ROBOT_PREFIX: &str = "robot-";
/// Common-name prefix of stations.
pub const STATION_PREFIX: &str = "station-";

/// Errors of the mission keys.
#[derive(Debug, thiserror::Error)]
pub enum KeysError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The file is already there; keys are never overwritten.
    #[error("{0} already exists: refusing to overwrite it (keys are never replaced in place)")]
    Exists(PathBuf),
    /// The directory holds no mission CA.
    #[error(
        "{0} holds no mission ({CA_CERT_FILE} is missing): run `rescue-station keys init DIR` first"
    )]
    NoMission(PathBuf),
    /// Adding an identity needs the CA's private key.
    #[error("{0} is missing: certificates can only be added where the mission CA's key is")]
    NoCaKey(PathBuf),
    /// An identity name that is not `robot-<id>` or `station-<name>`.
    #[error(
        "identity {0:?}: expected robot-<id> or station-<name>, with 1-64 characters of A-Z a-z 0-9 _ - after the prefix"
    )]
    BadName(String),
    /// A certificate or key that does not parse, or does not fit.
    #[error("{path}: {what}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// The certificate library failed.
    #[error("cannot make the certificate: {0}")]
    Generate(String),
    /// The identity asked for has no certificate (or no key) in the directory.
    #[error("no identity {name:?} in {dir} (present: {present})")]
    NoIdentity {
        /// The directory.
        dir: PathBuf,
        /// The identity asked for.
        name: String,
        /// What the directory holds, for the message.
        present: String,
    },
    /// A lifetime out of range.
    #[error("--days {0}: give 1 to {MAX_DAYS} days")]
    Days(u32),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> KeysError + '_ {
    move |source| KeysError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn generate(e: rcgen::Error) -> KeysError {
    KeysError::Generate(e.to_string())
}

/// What an identity is allowed to be.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// A robot: publishes under `rescue/<id>/`, obeys `cmd_vel`.
    Robot,
    /// A station (window, headless `map`, recorder): receives, drives.
    Station,
}

impl Role {
    /// Lower-case label.
    pub fn label(self) -> &'static str {
        match self {
            Role::Robot => "robot",
            Role::Station => "station",
        }
    }
}

/// A checked identity name: `robot-<id>` or `station-<name>`.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Identity {
    name: String,
    role: Role,
}

impl Identity {
    /// Parses and checks a common name.
    pub fn parse(name: &str) -> Result<Self, KeysError> {
        let (role, rest) = if let Some(id) = name.strip_prefix(ROBOT_PREFIX) {
            (Role::Robot, id)
        } else if let Some(n) = name.strip_prefix(STATION_PREFIX) {
            (Role::Station, n)
        } else {
            return Err(KeysError::BadName(name.chars().take(80).collect()));
        };
        validate_robot_id(rest).map_err(|_| KeysError::BadName(name.chars().take(80).collect()))?;
        Ok(Self {
            name: name.to_string(),
            role,
        })
    }

    /// The identity of robot `id`.
    pub fn robot(id: &str) -> Result<Self, KeysError> {
        Self::parse(&format!("{ROBOT_PREFIX}{id}"))
    }

    /// The identity of station `name`.
    pub fn station(name: &str) -> Result<Self, KeysError> {
        Self::parse(&format!("{STATION_PREFIX}{name}"))
    }

    /// The common name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Robot or station.
    pub fn role(&self) -> Role {
        self.role
    }

    /// The robot id (for robots): the key chunk it may publish under.
    pub fn robot_id(&self) -> Option<&str> {
        match self.role {
            Role::Robot => self.name.strip_prefix(ROBOT_PREFIX),
            Role::Station => None,
        }
    }

    /// The certificate file in `dir`.
    pub fn cert_path(&self, dir: &Path) -> PathBuf {
        dir.join(format!("{}.pem", self.name))
    }

    /// The private key file in `dir`.
    pub fn key_path(&self, dir: &Path) -> PathBuf {
        dir.join(format!("{}.key", self.name))
    }
}

impl std::fmt::Display for Identity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name)
    }
}

/// A certificate as read back: who, until when, and its DER bytes.
#[derive(Clone, Debug)]
pub struct CertInfo {
    /// The file.
    pub path: PathBuf,
    /// Subject common name.
    pub common_name: String,
    /// Subject organisation (the mission name).
    pub organisation: String,
    /// Start of validity, Unix seconds.
    pub not_before: i64,
    /// End of validity, Unix seconds.
    pub not_after: i64,
    /// SHA-256 of the DER certificate, `AB:CD:…`.
    pub fingerprint: String,
    /// The DER bytes.
    pub der: Vec<u8>,
    /// The subject public key (the BIT STRING's bytes).
    pub public_key: Vec<u8>,
}

impl CertInfo {
    /// Reads and parses one PEM certificate.
    pub fn read(path: &Path) -> Result<Self, KeysError> {
        let text = fs::read(path).map_err(io(path))?;
        let invalid = |what: String| KeysError::Invalid {
            path: path.to_path_buf(),
            what,
        };
        let (_, pem) = x509_parser::pem::parse_x509_pem(&text)
            .map_err(|e| invalid(format!("not a PEM certificate ({e})")))?;
        let der = pem.contents;
        let (_, cert) = x509_parser::parse_x509_certificate(&der)
            .map_err(|e| invalid(format!("not an X.509 certificate ({e})")))?;
        let attr = |oid: x509_parser::oid_registry::Oid<'static>| {
            cert.subject()
                .iter_by_oid(&oid)
                .next()
                .and_then(|a| a.as_str().ok())
                .unwrap_or("")
                .to_string()
        };
        let common_name = attr(x509_parser::oid_registry::OID_X509_COMMON_NAME);
        let organisation = attr(x509_parser::oid_registry::OID_X509_ORGANIZATION_NAME);
        let validity = cert.validity();
        let public_key = cert.public_key().subject_public_key.data.to_vec();
        Ok(Self {
            path: path.to_path_buf(),
            common_name,
            organisation,
            not_before: validity.not_before.timestamp(),
            not_after: validity.not_after.timestamp(),
            fingerprint: fingerprint(&der),
            public_key,
            der,
        })
    }

    /// The end of validity as a UTC date and time.
    pub fn expires(&self) -> String {
        format_unix(self.not_after)
    }

    /// True when `now` (Unix seconds) is outside the validity period.
    pub fn expired_at(&self, now: i64) -> bool {
        now < self.not_before || now > self.not_after
    }
}

/// `2027-03-01 12:00 UTC`.
pub fn format_unix(t: i64) -> String {
    chrono::DateTime::from_timestamp(t, 0).map_or_else(
        || format!("{t} s"),
        |d| d.format("%Y-%m-%d %H:%M UTC").to_string(),
    )
}

/// SHA-256 fingerprint, upper-case hex pairs joined by `:`.
pub fn fingerprint(der: &[u8]) -> String {
    let d = ring::digest::digest(&ring::digest::SHA256, der);
    d.as_ref()
        .iter()
        .map(|b| format!("{b:02X}"))
        .collect::<Vec<_>>()
        .join(":")
}

fn now_unix() -> i64 {
    time::OffsetDateTime::now_utc().unix_timestamp()
}

/// Writes a new file (never replacing one) with `mode`, and syncs it.
fn write_new(path: &Path, bytes: &[u8], mode: u32) -> Result<(), KeysError> {
    let mut options = OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(mode);
    }
    #[cfg(not(unix))]
    let _ = mode;
    let mut f = options.open(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::AlreadyExists {
            KeysError::Exists(path.to_path_buf())
        } else {
            KeysError::Io {
                path: path.to_path_buf(),
                source: e,
            }
        }
    })?;
    f.write_all(bytes).map_err(io(path))?;
    f.sync_all().map_err(io(path))
}

/// Writes a key and its certificate as a pair: both or neither.
fn write_pair(
    key_path: &Path,
    key_pem: &str,
    cert_path: &Path,
    cert_pem: &str,
) -> Result<(), KeysError> {
    for p in [key_path, cert_path] {
        if p.exists() {
            return Err(KeysError::Exists(p.to_path_buf()));
        }
    }
    write_new(key_path, key_pem.as_bytes(), 0o600)?;
    if let Err(e) = write_new(cert_path, cert_pem.as_bytes(), 0o644) {
        // Leave nothing half-made behind: the key we just wrote is useless without it.
        let _ = fs::remove_file(key_path);
        return Err(e);
    }
    if let Some(dir) = cert_path.parent()
        && let Ok(d) = File::open(dir)
    {
        let _ = d.sync_all();
    }
    Ok(())
}

fn validity(params: &mut CertificateParams, days: u32) -> Result<(), KeysError> {
    if days == 0 || days > MAX_DAYS {
        return Err(KeysError::Days(days));
    }
    let now = time::OffsetDateTime::now_utc();
    // An hour of slack for clocks a little behind.
    params.not_before = now - time::Duration::hours(1);
    params.not_after = now + time::Duration::days(i64::from(days));
    Ok(())
}

fn random_serial() -> Result<SerialNumber, KeysError> {
    let mut bytes = [0u8; 16];
    ring::rand::SecureRandom::fill(&ring::rand::SystemRandom::new(), &mut bytes)
        .map_err(|_| KeysError::Generate("no system randomness for a serial number".into()))?;
    // Positive, and never starting with a zero byte (a DER INTEGER must be minimal).
    bytes[0] = (bytes[0] & 0x7f) | 0x40;
    Ok(SerialNumber::from_slice(&bytes))
}

fn ca_name(mission: &str) -> DistinguishedName {
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, format!("{mission} mission CA"));
    dn.push(DnType::OrganizationName, mission);
    dn
}

fn ca_params(dn: DistinguishedName) -> CertificateParams {
    let mut p = CertificateParams::default();
    p.distinguished_name = dn;
    // Path length 0: the CA signs robots and stations, never another CA.
    p.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    p.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    p
}

/// What `keys init` made.
#[derive(Clone, Debug)]
pub struct CaSummary {
    /// The mission name (the CA's organisation).
    pub mission: String,
    /// The CA certificate.
    pub cert: CertInfo,
    /// True when `ca.key` is in the directory.
    pub has_key: bool,
}

/// `keys init DIR`: creates the directory (0700) if needed and a new mission CA in it. `mission`
/// defaults to the directory's name.
pub fn init(dir: &Path, mission: Option<&str>, days: u32) -> Result<CaSummary, KeysError> {
    let mission = match mission {
        Some(m) => m.trim().to_string(),
        None => dir
            .canonicalize()
            .unwrap_or_else(|_| dir.to_path_buf())
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "mission".into()),
    };
    if mission.is_empty() || mission.len() > 64 || mission.chars().any(char::is_control) {
        return Err(KeysError::Invalid {
            path: dir.to_path_buf(),
            what: format!("mission name {mission:?}: give 1-64 printable characters"),
        });
    }
    create_private_dir(dir)?;
    let mut params = ca_params(ca_name(&mission));
    validity(&mut params, days)?;
    params.serial_number = Some(random_serial()?);
    let key = KeyPair::generate().map_err(generate)?;
    let cert = params.self_signed(&key).map_err(generate)?;
    write_pair(
        &dir.join(CA_KEY_FILE),
        &key.serialize_pem(),
        &dir.join(CA_CERT_FILE),
        &cert.pem(),
    )?;
    Ok(CaSummary {
        mission,
        cert: CertInfo::read(&dir.join(CA_CERT_FILE))?,
        has_key: true,
    })
}

fn create_private_dir(dir: &Path) -> Result<(), KeysError> {
    if dir.is_dir() {
        return Ok(());
    }
    let mut builder = fs::DirBuilder::new();
    builder.recursive(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::DirBuilderExt;
        builder.mode(0o700);
    }
    builder.create(dir).map_err(io(dir))
}

fn read_ca(dir: &Path) -> Result<CertInfo, KeysError> {
    let path = dir.join(CA_CERT_FILE);
    if !path.exists() {
        return Err(KeysError::NoMission(dir.to_path_buf()));
    }
    CertInfo::read(&path)
}

/// `keys add DIR --robot ID` / `--station NAME`: a key and a certificate signed by the mission CA.
pub fn add(dir: &Path, identity: &Identity, days: u32) -> Result<CertInfo, KeysError> {
    let ca = read_ca(dir)?;
    let ca_key_path = dir.join(CA_KEY_FILE);
    if !ca_key_path.exists() {
        return Err(KeysError::NoCaKey(ca_key_path));
    }
    let ca_key_pem = fs::read_to_string(&ca_key_path).map_err(io(&ca_key_path))?;
    let ca_key = KeyPair::from_pem(&ca_key_pem).map_err(|e| KeysError::Invalid {
        path: ca_key_path.clone(),
        what: format!("not a private key ({e})"),
    })?;
    if ca_key.public_key_raw() != ca.public_key.as_slice() {
        return Err(KeysError::Invalid {
            path: ca_key_path,
            what: format!("this key does not belong to {}", ca.path.display()),
        });
    }
    // The issuer is named exactly as the CA certificate names itself, so chains verify.
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, ca.common_name.clone());
    dn.push(DnType::OrganizationName, ca.organisation.clone());
    let issuer = Issuer::new(ca_params(dn), ca_key);

    let mut params = CertificateParams::default();
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, identity.name());
    dn.push(DnType::OrganizationName, ca.organisation.clone());
    params.distinguished_name = dn;
    if !identity.name().contains('_')
        && let Ok(name) = identity.name().to_string().try_into()
    {
        // A DNS name for tools that want one; peers are identified by the common name.
        params.subject_alt_names = vec![rcgen::SanType::DnsName(name)];
    }
    params.is_ca = IsCa::ExplicitNoCa;
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    // Every node both listens and connects: it is a TLS server and client.
    params.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    validity(&mut params, days)?;
    params.serial_number = Some(random_serial()?);
    let key = KeyPair::generate().map_err(generate)?;
    let cert = params.signed_by(&key, &issuer).map_err(generate)?;
    verify_signed_by(cert.der(), &ca.der).map_err(|what| KeysError::Invalid {
        path: identity.cert_path(dir),
        what: format!("the new certificate does not verify against the CA: {what}"),
    })?;
    write_pair(
        &identity.key_path(dir),
        &key.serialize_pem(),
        &identity.cert_path(dir),
        &cert.pem(),
    )?;
    CertInfo::read(&identity.cert_path(dir))
}

/// Checks that `cert_der` chains to the CA `ca_der` right now, for both TLS roles.
fn verify_signed_by(cert_der: &[u8], ca_der: &[u8]) -> Result<(), String> {
    let ca = CertificateDer::from(ca_der);
    let anchor = webpki::anchor_from_trusted_cert(&ca).map_err(|e| format!("CA: {e}"))?;
    let leaf = CertificateDer::from(cert_der);
    let ee = webpki::EndEntityCert::try_from(&leaf).map_err(|e| e.to_string())?;
    let now = UnixTime::since_unix_epoch(std::time::Duration::from_secs(
        u64::try_from(now_unix()).unwrap_or(0),
    ));
    let algs = [
        webpki::ring::ECDSA_P256_SHA256,
        webpki::ring::ECDSA_P384_SHA384,
    ];
    for usage in [
        webpki::KeyUsage::client_auth(),
        webpki::KeyUsage::server_auth(),
    ] {
        ee.verify_for_usage(
            &algs,
            std::slice::from_ref(&anchor),
            &[],
            now,
            usage,
            None,
            None,
        )
        .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// One identity found in a keys directory.
#[derive(Clone, Debug)]
pub struct IdentityEntry {
    /// The name from the file (`robot-r1`).
    pub name: String,
    /// Robot or station (`None` when the name is not a valid identity).
    pub role: Option<Role>,
    /// The certificate, when it parses.
    pub cert: Option<CertInfo>,
    /// The private key is in the directory.
    pub has_key: bool,
    /// What is wrong with it, if anything (expired, not from this CA, key readable by others…).
    pub problems: Vec<String>,
}

impl IdentityEntry {
    /// True when it can be used: a certificate from this CA, valid now, named as its file.
    pub fn is_valid(&self) -> bool {
        self.problems.is_empty() && self.cert.is_some() && self.role.is_some()
    }
}

/// Who is in a mission: what `keys list` shows.
#[derive(Clone, Debug)]
pub struct MissionListing {
    /// The directory.
    pub dir: PathBuf,
    /// The CA.
    pub ca: CaSummary,
    /// Problems of the CA (expired, key readable by others).
    pub ca_problems: Vec<String>,
    /// Every `*.pem` other than the CA, sorted by name.
    pub identities: Vec<IdentityEntry>,
}

impl MissionListing {
    /// The valid identities (certificate from this CA, valid now).
    pub fn members(&self) -> impl Iterator<Item = Identity> + '_ {
        self.identities
            .iter()
            .filter(|e| e.is_valid())
            .filter_map(|e| Identity::parse(&e.name).ok())
    }
}

#[cfg(unix)]
fn readable_by_others(path: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    fs::metadata(path).is_ok_and(|m| m.permissions().mode() & 0o077 != 0)
}

#[cfg(not(unix))]
fn readable_by_others(_path: &Path) -> bool {
    false
}

/// `keys list DIR`: the CA and every identity, each checked.
pub fn list(dir: &Path) -> Result<MissionListing, KeysError> {
    let ca = read_ca(dir)?;
    let now = now_unix();
    let ca_key = dir.join(CA_KEY_FILE);
    let mut ca_problems = Vec::new();
    if ca.expired_at(now) {
        ca_problems.push(format!("expired (valid until {})", ca.expires()));
    }
    if readable_by_others(&ca_key) {
        ca_problems.push(format!("{CA_KEY_FILE} is readable by others: chmod 600 it"));
    }
    let mut identities = Vec::new();
    let entries = fs::read_dir(dir).map_err(io(dir))?;
    for entry in entries {
        let entry = entry.map_err(io(dir))?;
        let path = entry.path();
        let Some(name) = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_suffix(".pem"))
        else {
            continue;
        };
        if name == "ca" {
            continue;
        }
        identities.push(check_identity(dir, name, &ca, now));
    }
    identities.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(MissionListing {
        dir: dir.to_path_buf(),
        ca: CaSummary {
            mission: ca.organisation.clone(),
            has_key: ca_key.exists(),
            cert: ca,
        },
        ca_problems,
        identities,
    })
}

fn check_identity(dir: &Path, name: &str, ca: &CertInfo, now: i64) -> IdentityEntry {
    let mut problems = Vec::new();
    let role = match Identity::parse(name) {
        Ok(id) => Some(id.role()),
        Err(_) => {
            problems.push("not a robot-<id> or station-<name> file".to_string());
            None
        }
    };
    let key_path = dir.join(format!("{name}.key"));
    let has_key = key_path.exists();
    let cert = match CertInfo::read(&dir.join(format!("{name}.pem"))) {
        Ok(c) => Some(c),
        Err(e) => {
            problems.push(e.to_string());
            None
        }
    };
    if let Some(c) = &cert {
        if c.common_name != name {
            problems.push(format!(
                "its common name is {:?}, not the file's name",
                c.common_name
            ));
        }
        if c.expired_at(now) {
            problems.push(format!("expired (valid until {})", c.expires()));
        } else if let Err(e) = verify_signed_by(&c.der, &ca.der) {
            problems.push(format!("not signed by this mission's CA ({e})"));
        }
        if has_key {
            match fs::read_to_string(&key_path)
                .ok()
                .and_then(|pem| KeyPair::from_pem(&pem).ok())
            {
                Some(k) if k.public_key_raw() == c.public_key.as_slice() => {}
                Some(_) => problems.push("its key does not belong to its certificate".into()),
                None => problems.push(format!("{name}.key is not a private key")),
            }
            if readable_by_others(&key_path) {
                problems.push(format!("{name}.key is readable by others: chmod 600 it"));
            }
        }
    }
    IdentityEntry {
        name: name.to_string(),
        role,
        cert,
        has_key,
        problems,
    }
}

/// What a node needs to join the mission: its own certificate and key, the CA, and who else is in
/// it (for the access-control rules).
#[derive(Clone, Debug)]
pub struct LoadedMission {
    /// The keys directory.
    pub dir: PathBuf,
    /// This node.
    pub identity: Identity,
    /// `ca.pem`.
    pub ca_cert: PathBuf,
    /// This node's certificate.
    pub cert: PathBuf,
    /// This node's private key.
    pub key: PathBuf,
    /// Every valid identity in the directory (this node's included), by common name.
    pub members: Vec<Identity>,
    /// Mission name.
    pub mission: String,
    /// CA fingerprint.
    pub ca_fingerprint: String,
    /// When this node's certificate expires.
    pub expires: String,
}

/// Checks that `identity` can join the mission in `dir` (its certificate is from this CA, valid
/// now, and its key is there and belongs to it) and lists the other members.
pub fn load(dir: &Path, identity: &Identity) -> Result<LoadedMission, KeysError> {
    let listing = list(dir)?;
    if let Some(p) = listing
        .ca_problems
        .iter()
        .find(|p| p.starts_with("expired"))
    {
        return Err(KeysError::Invalid {
            path: listing.ca.cert.path.clone(),
            what: format!("the mission CA is {p}"),
        });
    }
    let present = || {
        let names: Vec<&str> = listing
            .identities
            .iter()
            .filter(|e| e.has_key)
            .map(|e| e.name.as_str())
            .collect();
        if names.is_empty() {
            "no identity with its key".to_string()
        } else {
            names.join(", ")
        }
    };
    let Some(entry) = listing
        .identities
        .iter()
        .find(|e| e.name == identity.name())
    else {
        return Err(KeysError::NoIdentity {
            dir: dir.to_path_buf(),
            name: identity.name().to_string(),
            present: present(),
        });
    };
    if !entry.has_key {
        return Err(KeysError::NoIdentity {
            dir: dir.to_path_buf(),
            name: format!("{} (its .key is missing)", identity.name()),
            present: present(),
        });
    }
    // A key readable by others is a warning in `keys list`, but this node would be using it.
    if let Some(p) = entry.problems.first() {
        return Err(KeysError::Invalid {
            path: identity.cert_path(dir),
            what: p.clone(),
        });
    }
    let expires = entry
        .cert
        .as_ref()
        .map(CertInfo::expires)
        .unwrap_or_default();
    Ok(LoadedMission {
        dir: dir.to_path_buf(),
        identity: identity.clone(),
        ca_cert: dir.join(CA_CERT_FILE),
        cert: identity.cert_path(dir),
        key: identity.key_path(dir),
        members: listing.members().collect(),
        mission: listing.ca.mission.clone(),
        ca_fingerprint: listing.ca.cert.fingerprint.clone(),
        expires,
    })
}

/// The only station identity whose key is in `dir`, for `--keys DIR` without `--identity`.
pub fn sole_station(dir: &Path) -> Result<Identity, KeysError> {
    let listing = list(dir)?;
    let stations: Vec<&IdentityEntry> = listing
        .identities
        .iter()
        .filter(|e| e.has_key && e.role == Some(Role::Station))
        .collect();
    match stations.as_slice() {
        [one] => Identity::parse(&one.name),
        _ => Err(KeysError::NoIdentity {
            dir: dir.to_path_buf(),
            name: "station-<name> (give --identity)".into(),
            present: if stations.is_empty() {
                "no station key".into()
            } else {
                stations
                    .iter()
                    .map(|e| e.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            },
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_checked() {
        assert_eq!(Identity::parse("robot-r1").unwrap().robot_id(), Some("r1"));
        assert_eq!(
            Identity::parse("station-ops").unwrap().role(),
            Role::Station
        );
        for bad in [
            "r1",
            "robot-",
            "robot-a/b",
            "station-a*",
            "robot-é",
            "admin",
        ] {
            assert!(Identity::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn init_add_list_and_refusals() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("m1");
        let ca = init(&dir, Some("Drill 7"), 30).unwrap();
        assert_eq!(ca.mission, "Drill 7");
        assert_eq!(ca.cert.common_name, "Drill 7 mission CA");
        assert!(matches!(
            init(&dir, None, 30),
            Err(KeysError::Exists(p)) if p.ends_with(CA_KEY_FILE)
        ));
        let r1 = Identity::robot("r1").unwrap();
        let st = Identity::station("ops").unwrap();
        add(&dir, &r1, 10).unwrap();
        add(&dir, &st, 10).unwrap();
        let again = add(&dir, &r1, 10).unwrap_err();
        assert!(
            again.to_string().contains("refusing to overwrite"),
            "{again}"
        );
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            for p in [dir.join(CA_KEY_FILE), r1.key_path(&dir), st.key_path(&dir)] {
                let mode = fs::metadata(&p).unwrap().permissions().mode() & 0o777;
                assert_eq!(mode, 0o600, "{}", p.display());
            }
            let mode = fs::metadata(&dir).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o700);
        }
        let l = list(&dir).unwrap();
        assert!(l.ca_problems.is_empty(), "{:?}", l.ca_problems);
        let names: Vec<&str> = l.identities.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["robot-r1", "station-ops"]);
        assert!(l.identities.iter().all(IdentityEntry::is_valid));
        assert_eq!(l.members().count(), 2);
        let m = load(&dir, &r1).unwrap();
        assert_eq!(m.members.len(), 2);
        assert_eq!(m.mission, "Drill 7");
        assert_eq!(sole_station(&dir).unwrap(), st);

        // A certificate from another mission's CA dropped into this directory is flagged.
        let other = tmp.path().join("m2");
        init(&other, None, 30).unwrap();
        let r9 = Identity::robot("r9").unwrap();
        add(&other, &r9, 10).unwrap();
        fs::copy(r9.cert_path(&other), r9.cert_path(&dir)).unwrap();
        fs::copy(r9.key_path(&other), r9.key_path(&dir)).unwrap();
        let l = list(&dir).unwrap();
        let e = l.identities.iter().find(|e| e.name == "robot-r9").unwrap();
        assert!(
            e.problems
                .iter()
                .any(|p| p.contains("not signed by this mission")),
            "{:?}",
            e.problems
        );
        assert_eq!(l.members().count(), 2);
        let err = load(&dir, &r9).unwrap_err().to_string();
        assert!(err.contains("not signed by this mission"), "{err}");
        // Another mission's CA key cannot sign for this one.
        fs::remove_file(dir.join(CA_KEY_FILE)).unwrap();
        assert!(matches!(
            add(&dir, &Identity::robot("r2").unwrap(), 10),
            Err(KeysError::NoCaKey(_))
        ));
        fs::copy(other.join(CA_KEY_FILE), dir.join(CA_KEY_FILE)).unwrap();
        let err = add(&dir, &Identity::robot("r2").unwrap(), 10).unwrap_err();
        assert!(err.to_string().contains("does not belong"), "{err}");
        assert!(!Identity::robot("r2").unwrap().key_path(&dir).exists());
        // No mission, no identity.
        assert!(matches!(
            list(&tmp.path().join("nothing")),
            Err(KeysError::NoMission(_))
        ));
        let err = load(&other, &Identity::robot("r1").unwrap()).unwrap_err();
        assert!(err.to_string().contains("robot-r9"), "{err}");
    }
}
