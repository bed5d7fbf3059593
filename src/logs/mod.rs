//! Robot log input: Carmen logs (`.clf` / `.log`, optionally gzip-compressed) and DP-SLAM text logs.
//!
//! [`LogReader`] streams a log line by line (constant memory, byte counters for progress bars) and
//! yields [`LogEvent`]s; [`read_log`] collects a whole file into a [`Log`] with [`LogStats`].
//!
//! - **Compression** is detected from the gzip magic bytes (`1f 8b`), not from the file extension.
//! - **Format** is detected from content: the first line whose keyword is known decides
//!   (`Odometry` / `Laser` → [`LogFormat::DpSlam`], `FLASER` / `ODOM` / `PARAM` / … → [`LogFormat::Carmen`]).
//!   Lines before that are comments or unknown messages, which both formats ignore anyway.
//!   [`LogOptions::format`] forces a format.
//! - **Robustness**: any byte sequence is handled without panicking. A malformed line is a
//!   [`LogError::Malformed`] naming the file, the line number and what was wrong, or, with
//!   [`LogOptions::skip_malformed`], it is skipped and counted in [`LogStats::skipped_malformed`].
//!   Counts are checked against the line's field count before anything is allocated from them.
//! - **Ranges are kept raw**: no-return readings (the laser maximum) and NaN ranges are passed through;
//!   the mapper discards what it does not trust. [`LogReader::laser_max_range`] reports the laser
//!   maximum when the log states it.
//!
//! Field numbers in error messages count from 1 with the message keyword as field 1 (like awk's `$N`).
//!
//! Frames: Carmen and DP-SLAM poses are in the robot's odometry/map frame (see [`crate::mapping::geometry`]).

// The team rule "never panic on user data" is enforced for this module's non-test code.
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic
    )
)]

mod carmen;
mod dpslam;
pub mod poses;
pub mod writer;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

use crate::mapping::scan::{LaserScan, OdometryReading};

pub use dpslam::DPSLAM_TIME_STEP;

/// Largest beam / remission count accepted in one line; larger counts are malformed.
pub const MAX_BEAMS: usize = 100_000;

/// Longest line accepted, in bytes. A 100 000-beam line with remissions stays well below it;
/// the limit keeps a newline-free (binary or corrupt) file from being read into one huge buffer.
pub const MAX_LINE_BYTES: usize = 8 << 20;

/// How many skipped malformed lines are reported individually through `tracing::warn!`.
const MAX_WARNINGS: u64 = 5;

/// Cap on distinct ignored message types tracked by name, so token soup cannot grow the map unboundedly.
const MAX_IGNORED_TYPES: usize = 64;

/// Longest token quoted verbatim in an error message.
const MAX_QUOTED_TOKEN: usize = 40;

/// Text log formats understood by [`LogReader`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum LogFormat {
    /// Carmen log (`FLASER`, `ROBOTLASER1`, `ODOM`, `PARAM` lines; other messages are ignored).
    Carmen,
    /// DP-SLAM log: alternating `Odometry x y theta` and `Laser n r1..rn` lines, no timestamps.
    DpSlam,
}

/// How to read a log.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LogOptions {
    /// Force a format; `None` detects it from the content.
    pub format: Option<LogFormat>,
    /// Skip malformed lines (counted in [`LogStats::skipped_malformed`]) instead of returning an error.
    pub skip_malformed: bool,
}

/// One thing a log line delivers.
#[derive(Clone, Debug, PartialEq)]
pub enum LogEvent {
    /// A laser scan with its sensor pose.
    Scan(LaserScan),
    /// An odometry reading (robot pose in the odometry frame).
    Odometry(OdometryReading),
    /// A Carmen `PARAM` line: a configuration value of the recording robot.
    Param {
        /// Parameter name, e.g. `laser_front_laser_fov`.
        name: String,
        /// Parameter value as written in the log.
        value: String,
    },
}

/// Line counts of a log read so far.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LogStats {
    /// Lines read (including comments, blank, ignored and malformed lines).
    pub lines: u64,
    /// Laser scans delivered.
    pub scans: u64,
    /// Odometry readings delivered.
    pub odometry: u64,
    /// `PARAM` lines delivered.
    pub params: u64,
    /// Comment lines (`#`).
    pub comments: u64,
    /// Empty or whitespace-only lines.
    pub blank: u64,
    /// Lines with a message type this reader does not use (e.g. `NEFF`, `RLASER`, `TRUEPOS`).
    pub ignored: u64,
    /// Ignored lines per message type (the first few dozen distinct types; the rest under `"<other>"`).
    pub ignored_by_type: BTreeMap<String, u64>,
    /// Malformed lines skipped because of [`LogOptions::skip_malformed`].
    pub skipped_malformed: u64,
}

/// A whole log read into memory by [`read_log`] / [`LogReader::read_all`].
#[derive(Clone, Debug, PartialEq)]
pub struct Log {
    /// Detected or forced format; `None` when no line revealed it (no usable content).
    pub format: Option<LogFormat>,
    /// All events in file order.
    pub events: Vec<LogEvent>,
    /// Line counts.
    pub stats: LogStats,
    /// Last value of every `PARAM` seen.
    pub params: BTreeMap<String, String>,
    /// Laser "no return" maximum in metres, when the log states it (see [`LogReader::laser_max_range`]).
    pub laser_max_range: Option<f64>,
}

impl Log {
    /// The laser scans, in file order.
    pub fn scans(&self) -> impl Iterator<Item = &LaserScan> {
        self.events.iter().filter_map(|e| match e {
            LogEvent::Scan(s) => Some(s),
            _ => None,
        })
    }

    /// The odometry readings, in file order.
    pub fn odometry(&self) -> impl Iterator<Item = &OdometryReading> {
        self.events.iter().filter_map(|e| match e {
            LogEvent::Odometry(o) => Some(o),
            _ => None,
        })
    }
}

/// Errors while reading a log.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The file could not be opened or its header could not be read.
    #[error("cannot open {}", .path.display())]
    Open {
        /// The path given.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// Reading failed part-way (I/O error or corrupt gzip stream). The reader stops after it.
    #[error("{file}:{line}: read error")]
    Read {
        /// File (or source) name.
        file: String,
        /// Line being read when it failed (1-based).
        line: u64,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// A line could not be parsed. The reader can continue with the next line.
    #[error("{file}:{line}: {kind}")]
    Malformed {
        /// File (or source) name.
        file: String,
        /// Line number (1-based).
        line: u64,
        /// What was wrong.
        kind: LineError,
    },
}

impl LogError {
    /// Line number the error refers to, if any.
    pub fn line(&self) -> Option<u64> {
        match self {
            LogError::Open { .. } => None,
            LogError::Read { line, .. } | LogError::Malformed { line, .. } => Some(*line),
        }
    }
}

/// What was wrong with one malformed line.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    /// The line is not valid UTF-8.
    #[error("line is not valid UTF-8 (invalid byte at column {column})")]
    NotUtf8 {
        /// 1-based byte column of the first invalid byte.
        column: usize,
    },
    /// The line exceeds [`MAX_LINE_BYTES`].
    #[error("line is longer than {max} bytes")]
    TooLong {
        /// The limit.
        max: usize,
    },
    /// Fewer fields than the message needs.
    #[error("{message} needs at least {expected} fields, line has {found}")]
    TooFewFields {
        /// Message keyword.
        message: String,
        /// Minimum field count (keyword included).
        expected: usize,
        /// Field count found (keyword included).
        found: usize,
    },
    /// More fields than the message allows (usually a wrong count or two lines run together).
    #[error("{message} has {found} fields, at most {expected} expected")]
    TooManyFields {
        /// Message keyword.
        message: String,
        /// Maximum field count (keyword included).
        expected: usize,
        /// Field count found (keyword included).
        found: usize,
    },
    /// A declared count does not match the number of fields that follow it.
    #[error(
        "{message} declares {declared} {what} but line has {available} fields after the count ({expected})"
    )]
    CountMismatch {
        /// Message keyword.
        message: String,
        /// What is counted (`ranges`, `remissions`).
        what: &'static str,
        /// The count written in the line.
        declared: usize,
        /// Fields after the count.
        available: usize,
        /// What the line should hold, in words.
        expected: String,
    },
    /// A field that should be a number is not.
    #[error("bad float '{token}' in field {field}")]
    BadFloat {
        /// 1-based field number (keyword = field 1).
        field: usize,
        /// The offending token (truncated if long).
        token: String,
    },
    /// A count field is not a non-negative integer.
    #[error("bad count '{token}' in field {field}")]
    BadCount {
        /// 1-based field number (keyword = field 1).
        field: usize,
        /// The offending token (truncated if long).
        token: String,
    },
    /// A count field is negative.
    #[error("negative count '{token}' in field {field}")]
    NegativeCount {
        /// 1-based field number (keyword = field 1).
        field: usize,
        /// The offending token (truncated if long).
        token: String,
    },
    /// A count field exceeds [`MAX_BEAMS`].
    #[error("count '{token}' in field {field} exceeds the limit of {max}")]
    CountTooLarge {
        /// 1-based field number (keyword = field 1).
        field: usize,
        /// The offending token (truncated if long).
        token: String,
        /// The limit.
        max: usize,
    },
    /// A pose, timestamp or other value that must be finite is NaN or infinite.
    #[error("non-finite {what} '{token}' in field {field}")]
    NonFinite {
        /// Which value (e.g. `pose`, `timestamp`).
        what: &'static str,
        /// 1-based field number (keyword = field 1).
        field: usize,
        /// The offending token (truncated if long).
        token: String,
    },
    /// A DP-SLAM `Laser` line came before any `Odometry` line, so it has no sensor pose.
    #[error("Laser line before any Odometry line (no sensor pose)")]
    LaserWithoutPose,
}

/// Result of parsing one line in a format-specific parser.
enum Parsed {
    /// The line produced an event.
    Event(LogEvent),
    /// The line is a message type this reader does not use.
    Ignored,
}

/// A `Read` adapter counting the bytes pulled from the source (compressed bytes for gzip),
/// so progress can be compared with the file size.
struct CountingReader<R> {
    inner: R,
    count: Arc<AtomicU64>,
}

impl<R: Read> Read for CountingReader<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

/// How one raw line read ended.
enum RawLine {
    /// End of input, nothing read.
    Eof,
    /// A line is in the buffer (terminator stripped).
    Line,
    /// The line exceeded [`MAX_LINE_BYTES`]; it was consumed and discarded.
    TooLong,
}

/// Streaming log reader: an iterator of [`LogEvent`]s.
///
/// After a [`LogError::Malformed`] item the iterator can be polled again and continues with the next
/// line; after a [`LogError::Read`] item it ends.
pub struct LogReader {
    name: String,
    reader: Box<dyn BufRead + Send>,
    bytes_read: Arc<AtomicU64>,
    total_bytes: Option<u64>,
    compressed: bool,
    options: LogOptions,
    format: Option<LogFormat>,
    buf: Vec<u8>,
    stats: LogStats,
    params: BTreeMap<String, String>,
    carmen: carmen::State,
    dpslam: dpslam::State,
    done: bool,
}

impl std::fmt::Debug for LogReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogReader")
            .field("name", &self.name)
            .field("format", &self.format)
            .field("compressed", &self.compressed)
            .field("bytes_read", &self.bytes_read())
            .field("total_bytes", &self.total_bytes)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl LogReader {
    /// Opens a log file (plain or gzip, detected by magic bytes).
    pub fn open(path: impl AsRef<Path>, options: LogOptions) -> Result<Self, LogError> {
        let path = path.as_ref();
        let open_err = |source| LogError::Open {
            path: path.to_path_buf(),
            source,
        };
        let file = File::open(path).map_err(open_err)?;
        // A failing metadata call only costs the progress total, not the read.
        let total = file.metadata().ok().map(|m| m.len());
        Self::from_reader(path.display().to_string(), file, total, options).map_err(|e| match e {
            LogError::Read { source, .. } => open_err(source),
            other => other,
        })
    }

    /// Reads a log from any byte source (plain or gzip). `name` is used in error messages;
    /// `total_bytes` is the source size for progress, if known.
    pub fn from_reader<R: Read + Send + 'static>(
        name: impl Into<String>,
        reader: R,
        total_bytes: Option<u64>,
        options: LogOptions,
    ) -> Result<Self, LogError> {
        let name = name.into();
        let bytes_read = Arc::new(AtomicU64::new(0));
        let mut counting = CountingReader {
            inner: reader,
            count: Arc::clone(&bytes_read),
        };
        // Read the magic bytes explicitly: a BufReader peek may return a single byte from a pipe.
        let mut head = [0u8; 2];
        let mut head_len = 0;
        while let Some(rest) = head.get_mut(head_len..) {
            if rest.is_empty() {
                break;
            }
            match counting.read(rest) {
                Ok(0) => break,
                Ok(n) => head_len += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(LogError::Read {
                        file: name,
                        line: 1,
                        source,
                    });
                }
            }
        }
        let head_bytes = head.get(..head_len).unwrap_or_default().to_vec();
        let compressed = head_bytes == [0x1f, 0x8b];
        let stream = io::Cursor::new(head_bytes).chain(counting);
        let reader: Box<dyn BufRead + Send> = if compressed {
            Box::new(BufReader::new(flate2::read::MultiGzDecoder::new(stream)))
        } else {
            Box::new(BufReader::new(stream))
        };
        Ok(Self {
            name,
            reader,
            bytes_read,
            total_bytes,
            compressed,
            format: options.format,
            options,
            buf: Vec::new(),
            stats: LogStats::default(),
            params: BTreeMap::new(),
            carmen: carmen::State::default(),
            dpslam: dpslam::State::default(),
            done: false,
        })
    }

    /// Name used in error messages (the path for [`LogReader::open`]).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Bytes consumed from the source so far (compressed bytes for gzip), for progress.
    pub fn bytes_read(&self) -> u64 {
        self.bytes_read.load(Ordering::Relaxed)
    }

    /// Size of the source in bytes (the file size; compressed size for gzip), if known.
    pub fn total_bytes(&self) -> Option<u64> {
        self.total_bytes
    }

    /// True when the source is gzip-compressed.
    pub fn is_compressed(&self) -> bool {
        self.compressed
    }

    /// Format forced by the options or detected so far (`None` until a line reveals it).
    pub fn format(&self) -> Option<LogFormat> {
        self.format
    }

    /// Line counts so far.
    pub fn stats(&self) -> &LogStats {
        &self.stats
    }

    /// Last value of every `PARAM` seen so far.
    pub fn params(&self) -> &BTreeMap<String, String> {
        &self.params
    }

    /// The laser's "no return" maximum in metres as stated by the log so far: the `maximum_range`
    /// field of the latest `ROBOTLASER1`, else `PARAM robot_front_laser_max`. `None` when the log
    /// does not say (e.g. mit-csail.clf, whose no-return value 81.91 appears only in the data).
    pub fn laser_max_range(&self) -> Option<f64> {
        self.carmen.max_range()
    }

    /// Reads the remaining events into a [`Log`]; stops at the first error.
    pub fn read_all(mut self) -> Result<Log, LogError> {
        let mut events = Vec::new();
        for event in &mut self {
            events.push(event?);
        }
        Ok(Log {
            format: self.format,
            events,
            laser_max_range: self.laser_max_range(),
            stats: self.stats,
            params: self.params,
        })
    }

    /// Reads one line into `self.buf` without the line terminator, bounded by [`MAX_LINE_BYTES`].
    fn read_raw_line(&mut self) -> io::Result<RawLine> {
        self.buf.clear();
        let limit = MAX_LINE_BYTES as u64 + 1;
        let n = (&mut self.reader)
            .take(limit)
            .read_until(b'\n', &mut self.buf)?;
        if n == 0 {
            return Ok(RawLine::Eof);
        }
        if self.buf.last() == Some(&b'\n') {
            self.buf.pop();
            if self.buf.last() == Some(&b'\r') {
                self.buf.pop();
            }
        } else if self.buf.len() > MAX_LINE_BYTES {
            self.buf.clear();
            self.discard_rest_of_line()?;
            return Ok(RawLine::TooLong);
        } else if self.buf.last() == Some(&b'\r') {
            // Last line without a newline, CRLF file.
            self.buf.pop();
        }
        Ok(RawLine::Line)
    }

    /// Skips input up to and including the next newline.
    fn discard_rest_of_line(&mut self) -> io::Result<()> {
        loop {
            let available = match self.reader.fill_buf() {
                Ok(b) => b,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            if available.is_empty() {
                return Ok(());
            }
            match available.iter().position(|&b| b == b'\n') {
                Some(pos) => {
                    self.reader.consume(pos + 1);
                    return Ok(());
                }
                None => {
                    let len = available.len();
                    self.reader.consume(len);
                }
            }
        }
    }

    /// Parses the line in `line`; `Ok(None)` for lines that produce no event.
    fn process_line(&mut self, line: &[u8]) -> Result<Option<LogEvent>, LineError> {
        let text = std::str::from_utf8(line).map_err(|e| LineError::NotUtf8 {
            column: e.valid_up_to() + 1,
        })?;
        let text = if self.stats.lines == 1 {
            text.strip_prefix('\u{feff}').unwrap_or(text)
        } else {
            text
        };
        let tokens: Vec<&str> = text.split_ascii_whitespace().collect();
        let Some(keyword) = tokens.first().copied() else {
            self.stats.blank += 1;
            return Ok(None);
        };
        if keyword.starts_with('#') {
            self.stats.comments += 1;
            return Ok(None);
        }
        if self.format.is_none() {
            self.format = detect_format(keyword);
        }
        let parsed = match self.format {
            Some(LogFormat::DpSlam) => self.dpslam.parse_line(&tokens)?,
            // Undecided lines have an unknown keyword; the Carmen parser ignores those.
            Some(LogFormat::Carmen) | None => self.carmen.parse_line(&tokens)?,
        };
        match parsed {
            Parsed::Event(event) => {
                match &event {
                    LogEvent::Scan(_) => self.stats.scans += 1,
                    LogEvent::Odometry(_) => self.stats.odometry += 1,
                    LogEvent::Param { name, value } => {
                        self.stats.params += 1;
                        self.params.insert(name.clone(), value.clone());
                    }
                }
                Ok(Some(event))
            }
            Parsed::Ignored => {
                self.stats.ignored += 1;
                let key = if self.stats.ignored_by_type.contains_key(keyword)
                    || self.stats.ignored_by_type.len() < MAX_IGNORED_TYPES
                {
                    quote(keyword)
                } else {
                    "<other>".to_owned()
                };
                *self.stats.ignored_by_type.entry(key).or_default() += 1;
                Ok(None)
            }
        }
    }
}

impl Iterator for LogReader {
    type Item = Result<LogEvent, LogError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if self.done {
                return None;
            }
            let line_no = self.stats.lines + 1;
            let result = match self.read_raw_line() {
                Err(source) => {
                    self.done = true;
                    return Some(Err(LogError::Read {
                        file: self.name.clone(),
                        line: line_no,
                        source,
                    }));
                }
                Ok(RawLine::Eof) => {
                    self.done = true;
                    return None;
                }
                Ok(RawLine::TooLong) => {
                    self.stats.lines = line_no;
                    Err(LineError::TooLong {
                        max: MAX_LINE_BYTES,
                    })
                }
                Ok(RawLine::Line) => {
                    self.stats.lines = line_no;
                    let line = std::mem::take(&mut self.buf);
                    let result = self.process_line(&line);
                    self.buf = line;
                    result
                }
            };
            match result {
                Ok(Some(event)) => return Some(Ok(event)),
                Ok(None) => {}
                Err(kind) if self.options.skip_malformed => {
                    self.stats.skipped_malformed += 1;
                    if self.stats.skipped_malformed <= MAX_WARNINGS {
                        tracing::warn!("{}:{line_no}: skipping malformed line: {kind}", self.name);
                    } else if self.stats.skipped_malformed == MAX_WARNINGS + 1 {
                        tracing::warn!(
                            "{}: more malformed lines skipped; further warnings suppressed",
                            self.name
                        );
                    }
                }
                Err(kind) => {
                    return Some(Err(LogError::Malformed {
                        file: self.name.clone(),
                        line: line_no,
                        kind,
                    }));
                }
            }
        }
    }
}

/// Reads a whole log file (see [`LogReader::open`] and [`LogReader::read_all`]).
pub fn read_log(path: impl AsRef<Path>, options: LogOptions) -> Result<Log, LogError> {
    LogReader::open(path, options)?.read_all()
}

/// Format revealed by a line's keyword, if it is one of either format's known keywords (also
/// used to tell a dropped file that is a log from one that is not).
pub fn detect_format(keyword: &str) -> Option<LogFormat> {
    const DPSLAM: [&str; 2] = ["odometry", "laser"];
    const CARMEN: [&str; 16] = [
        "flaser",
        "rlaser",
        "laser3",
        "laser4",
        "robotlaser0",
        "robotlaser1",
        "rawlaser1",
        "rawlaser2",
        "rawlaser3",
        "rawlaser4",
        "odom",
        "param",
        "sync",
        "truepos",
        "neff",
        "nmea",
    ];
    if DPSLAM.iter().any(|k| keyword.eq_ignore_ascii_case(k)) {
        Some(LogFormat::DpSlam)
    } else if CARMEN.iter().any(|k| keyword.eq_ignore_ascii_case(k)) {
        Some(LogFormat::Carmen)
    } else {
        None
    }
}

/// A token for an error message, truncated so a giant token cannot blow up the message.
fn quote(token: &str) -> String {
    match token.char_indices().nth(MAX_QUOTED_TOKEN) {
        Some((cut, _)) => format!("{}…", token.get(..cut).unwrap_or_default()),
        None => token.to_owned(),
    }
}

/// The token at `idx` (0-based; keyword = 0), or a "too few fields" error.
fn field<'a>(tokens: &[&'a str], idx: usize, message: &str) -> Result<&'a str, LineError> {
    tokens
        .get(idx)
        .copied()
        .ok_or_else(|| LineError::TooFewFields {
            message: message.to_owned(),
            expected: idx + 1,
            found: tokens.len(),
        })
}

/// Parses a float field (NaN / inf allowed).
fn parse_f64(tokens: &[&str], idx: usize, message: &str) -> Result<f64, LineError> {
    let token = field(tokens, idx, message)?;
    token.parse::<f64>().map_err(|_| LineError::BadFloat {
        field: idx + 1,
        token: quote(token),
    })
}

/// Parses a float field that must be finite (poses, timestamps, laser geometry).
fn parse_finite(
    tokens: &[&str],
    idx: usize,
    message: &str,
    what: &'static str,
) -> Result<f64, LineError> {
    let value = parse_f64(tokens, idx, message)?;
    if value.is_finite() {
        Ok(value)
    } else {
        Err(LineError::NonFinite {
            what,
            field: idx + 1,
            token: quote(tokens.get(idx).copied().unwrap_or_default()),
        })
    }
}

/// Parses three finite fields starting at `idx` as a pose.
fn parse_pose(
    tokens: &[&str],
    idx: usize,
    message: &str,
) -> Result<crate::mapping::geometry::Pose2, LineError> {
    Ok(crate::mapping::geometry::Pose2::new(
        parse_finite(tokens, idx, message, "pose")?,
        parse_finite(tokens, idx + 1, message, "pose")?,
        parse_finite(tokens, idx + 2, message, "pose")?,
    ))
}

/// Parses a count field: a non-negative integer no larger than [`MAX_BEAMS`].
fn parse_count(tokens: &[&str], idx: usize, message: &str) -> Result<usize, LineError> {
    let token = field(tokens, idx, message)?;
    let field_no = idx + 1;
    let (negative, digits) = match token.strip_prefix('-') {
        Some(rest) => (true, rest),
        None => (false, token.strip_prefix('+').unwrap_or(token)),
    };
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return Err(LineError::BadCount {
            field: field_no,
            token: quote(token),
        });
    }
    if negative && digits.bytes().any(|b| b != b'0') {
        return Err(LineError::NegativeCount {
            field: field_no,
            token: quote(token),
        });
    }
    // All digits, so parsing fails only on overflow, which is "too large" as well.
    let count = digits.parse::<u64>().unwrap_or(u64::MAX);
    if count > MAX_BEAMS as u64 {
        return Err(LineError::CountTooLarge {
            field: field_no,
            token: quote(token),
            max: MAX_BEAMS,
        });
    }
    Ok(usize::try_from(count).unwrap_or(MAX_BEAMS))
}

/// Parses `count` range fields starting at `idx`. NaN / inf ranges are kept (the mapper drops them).
fn parse_ranges(
    tokens: &[&str],
    idx: usize,
    count: usize,
    message: &str,
) -> Result<Vec<f32>, LineError> {
    let slice = tokens
        .get(idx..idx + count)
        .ok_or_else(|| LineError::TooFewFields {
            message: message.to_owned(),
            expected: idx + count,
            found: tokens.len(),
        })?;
    slice
        .iter()
        .enumerate()
        .map(|(k, token)| {
            token.parse::<f32>().map_err(|_| LineError::BadFloat {
                field: idx + k + 1,
                token: quote(token),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests;
