//! `rescue-station keys`: the mission's certificates (`init`, `add`, `list`), and the
//! `--keys DIR --identity NAME` flags every link command shares.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};

use crate::link::MissionKeys;
use crate::link::keys::{self, Identity, Role};

/// Arguments of `keys`.
#[derive(Debug, Args)]
pub struct KeysArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: KeysCommand,
}

/// The `keys` subcommands.
#[derive(Debug, Subcommand)]
pub enum KeysCommand {
    /// Create a mission: a new certificate authority, DIR/ca.pem and DIR/ca.key (DIR is created,
    /// readable by you only).
    Init {
        /// The mission's keys directory.
        dir: PathBuf,
        /// Mission name written into the certificates (default: the directory's name).
        #[arg(long)]
        mission: Option<String>,
        /// Lifetime of the CA in days.
        #[arg(long, default_value_t = keys::DEFAULT_CA_DAYS)]
        days: u32,
    },
    /// Add a robot (DIR/robot-ID.pem + .key) or a station (DIR/station-NAME.pem + .key), signed by
    /// the mission CA. Never overwrites.
    Add {
        /// The mission's keys directory (must hold ca.pem and ca.key).
        dir: PathBuf,
        /// A robot: its link id (`sim --robot-id ID`); certificate common name `robot-ID`.
        #[arg(
            long,
            value_name = "ID",
            conflicts_with = "station",
            required_unless_present = "station"
        )]
        robot: Option<String>,
        /// A station: certificate common name `station-NAME`.
        #[arg(long, value_name = "NAME")]
        station: Option<String>,
        /// Lifetime of the certificate in days.
        #[arg(long, default_value_t = keys::DEFAULT_IDENTITY_DAYS)]
        days: u32,
    },
    /// Show who is in the mission: the CA's fingerprint and every robot and station, with role,
    /// expiry and problems.
    List {
        /// The mission's keys directory.
        dir: PathBuf,
    },
}

/// `--keys DIR --identity NAME`, shared by the station window, `map`, `record` and `sim`.
#[derive(Debug, Clone, Args, Default)]
pub struct KeysFlags {
    /// Mission keys directory (`rescue-station keys init`): the link then runs over mutual TLS
    /// against the mission CA (tls/ endpoints only) with access control by certificate.
    #[arg(long, value_name = "DIR")]
    pub keys: Option<PathBuf>,
    /// Who this node is in the mission: `station-NAME` (default: the only station key in DIR), or
    /// for `sim` `robot-ID` (default: `robot-<robot-id>`).
    #[arg(long, value_name = "NAME", requires = "keys")]
    pub identity: Option<String>,
}

impl KeysFlags {
    /// The station's keys: `--identity` must be a `station-*`.
    pub fn station(&self) -> anyhow::Result<Option<MissionKeys>> {
        let Some(dir) = &self.keys else {
            return Ok(None);
        };
        let identity = match &self.identity {
            Some(name) => Identity::parse(name).context("--identity")?,
            None => keys::sole_station(dir).context("--keys without --identity")?,
        };
        if identity.role() != Role::Station {
            bail!(
                "--identity {identity}: a station needs a station-NAME identity (a robot's \
                 certificate may only publish its own robot's data)"
            );
        }
        Ok(Some(checked(dir, identity)?))
    }

    /// A robot's keys: `--identity` (default `robot-<robot_id>`) must be `robot-<robot_id>`.
    pub fn robot(&self, robot_id: &str) -> anyhow::Result<Option<MissionKeys>> {
        let Some(dir) = &self.keys else {
            return Ok(None);
        };
        let identity = match &self.identity {
            Some(name) => Identity::parse(name).context("--identity")?,
            None => Identity::robot(robot_id).context("--robot-id")?,
        };
        if identity.robot_id() != Some(robot_id) {
            bail!(
                "--identity {identity} with --robot-id {robot_id}: a robot publishes under \
                 rescue/{robot_id}/ only with the certificate robot-{robot_id}"
            );
        }
        Ok(Some(checked(dir, identity)?))
    }
}

/// Loads the mission once at start, so a missing or expired certificate is reported before any
/// window opens or session starts.
fn checked(dir: &Path, identity: Identity) -> anyhow::Result<MissionKeys> {
    let mission = keys::load(dir, &identity)
        .with_context(|| format!("cannot use the mission keys in {}", dir.display()))?;
    tracing::info!(
        "mission {:?} (CA {}): joining as {} (certificate valid until {}), {} members",
        mission.mission,
        short_fingerprint(&mission.ca_fingerprint),
        mission.identity,
        mission.expires,
        mission.members.len()
    );
    Ok(MissionKeys::new(dir, identity.name()))
}

fn short_fingerprint(f: &str) -> String {
    f.chars().take(23).collect::<String>() + "…"
}

/// Runs `keys`.
pub fn run(args: &KeysArgs) -> anyhow::Result<()> {
    match &args.command {
        KeysCommand::Init { dir, mission, days } => {
            let ca = keys::init(dir, mission.as_deref(), *days)
                .with_context(|| format!("cannot create a mission in {}", dir.display()))?;
            outln!(
                "mission {:?}: CA {} (valid until {})\n  {}\n  {} (private: keep it with the mission lead, never on a robot)",
                ca.mission,
                ca.cert.fingerprint,
                ca.cert.expires(),
                dir.join(keys::CA_CERT_FILE).display(),
                dir.join(keys::CA_KEY_FILE).display()
            )?;
            outln!(
                "next: rescue-station keys add {0} --robot ID, rescue-station keys add {0} --station NAME",
                dir.display()
            )?;
            Ok(())
        }
        KeysCommand::Add {
            dir,
            robot,
            station,
            days,
        } => {
            let identity = match (robot, station) {
                (Some(id), None) => Identity::robot(id).context("--robot")?,
                (None, Some(name)) => Identity::station(name).context("--station")?,
                _ => bail!("give either --robot ID or --station NAME"),
            };
            let cert = keys::add(dir, &identity, *days)
                .with_context(|| format!("cannot add {identity} to {}", dir.display()))?;
            outln!(
                "{identity} ({}), valid until {}\n  {}\n  {} (private, mode 0600)",
                identity.role().label(),
                cert.expires(),
                identity.cert_path(dir).display(),
                identity.key_path(dir).display()
            )?;
            Ok(())
        }
        KeysCommand::List { dir } => {
            let l = keys::list(dir)
                .with_context(|| format!("cannot read the mission in {}", dir.display()))?;
            std::io::Write::write_all(
                &mut std::io::stdout().lock(),
                format_listing(&l).as_bytes(),
            )?;
            Ok(())
        }
    }
}

/// The text `keys list` prints.
pub fn format_listing(l: &keys::MissionListing) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = writeln!(out, "mission {:?} in {}", l.ca.mission, l.dir.display());
    let _ = writeln!(
        out,
        "CA {:?}: SHA-256 {}\n   valid until {}; ca.key {}",
        l.ca.cert.common_name,
        l.ca.cert.fingerprint,
        l.ca.cert.expires(),
        if l.ca.has_key {
            "here (keep this directory's copy off the robots)"
        } else {
            "not here"
        }
    );
    for p in &l.ca_problems {
        let _ = writeln!(out, "   PROBLEM: {p}");
    }
    if l.identities.is_empty() {
        let _ = writeln!(out, "no robots or stations yet");
        return out;
    }
    let width = l
        .identities
        .iter()
        .map(|e| e.name.chars().count())
        .max()
        .unwrap_or(8)
        .max(8);
    let _ = writeln!(
        out,
        "{:width$}  {:7}  {:20}  {:3}  status",
        "identity", "role", "expires", "key"
    );
    for e in &l.identities {
        let role = e.role.map_or("?", Role::label);
        let expires = e
            .cert
            .as_ref()
            .map(keys::CertInfo::expires)
            .unwrap_or_else(|| "-".into());
        let status = if e.problems.is_empty() {
            "ok".to_string()
        } else {
            e.problems.join("; ")
        };
        let _ = writeln!(
            out,
            "{:width$}  {:7}  {:20}  {:3}  {}",
            e.name,
            role,
            expires,
            if e.has_key { "yes" } else { "no" },
            status
        );
    }
    out
}
