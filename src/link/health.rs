//! Link health as plain numbers for the UI: presence, per-stream message age and rate, bytes/s,
//! resyncs, decode errors.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use serde::Serialize;

use super::protocol::Stream;

/// Rates are averaged over this window.
pub const RATE_WINDOW: Duration = Duration::from_secs(5);

/// Counters of one stream of one robot.
#[derive(Clone, Debug, Default)]
pub struct StreamHealth {
    /// Messages received (decoded or not).
    pub messages: u64,
    /// Payload bytes received.
    pub bytes: u64,
    /// Messages refused by the decoder.
    pub decode_errors: u64,
    /// When the last message arrived.
    pub last_at: Option<Instant>,
    recent: VecDeque<(Instant, usize)>,
}

impl StreamHealth {
    /// Counts one message of `bytes` bytes arriving at `now`.
    pub fn record(&mut self, now: Instant, bytes: usize) {
        self.messages = self.messages.saturating_add(1);
        self.bytes = self.bytes.saturating_add(bytes as u64);
        self.last_at = Some(now);
        self.recent.push_back((now, bytes));
        while let Some(&(t, _)) = self.recent.front() {
            if now.saturating_duration_since(t) > RATE_WINDOW {
                self.recent.pop_front();
            } else {
                break;
            }
        }
    }

    /// Time since the last message, if any arrived.
    pub fn age(&self, now: Instant) -> Option<Duration> {
        self.last_at.map(|t| now.saturating_duration_since(t))
    }

    fn window(&self, now: Instant) -> impl Iterator<Item = &(Instant, usize)> {
        self.recent
            .iter()
            .filter(move |(t, _)| now.saturating_duration_since(*t) <= RATE_WINDOW)
    }

    /// Messages per second over the last [`RATE_WINDOW`].
    pub fn rate_hz(&self, now: Instant) -> f64 {
        self.window(now).count() as f64 / RATE_WINDOW.as_secs_f64()
    }

    /// Bytes per second over the last [`RATE_WINDOW`].
    pub fn bytes_per_s(&self, now: Instant) -> f64 {
        self.window(now).fold(0.0, |acc, (_, b)| acc + *b as f64) / RATE_WINDOW.as_secs_f64()
    }
}

/// Health of one robot's link.
#[derive(Clone, Debug, Default)]
pub struct LinkHealth {
    /// The robot's liveliness token is visible.
    pub present: bool,
    /// How often presence changed (appeared or vanished).
    pub presence_changes: u64,
    /// Per-stream counters.
    pub streams: BTreeMap<Stream, StreamHealth>,
    /// Snapshot resyncs started (late join, gap, new epoch, reconnect).
    pub resyncs: u64,
    /// Snapshots applied.
    pub snapshots_applied: u64,
    /// Deltas applied in sequence.
    pub deltas_applied: u64,
    /// Deltas ignored because the station already had them (or they belong to an ended epoch).
    pub stale_deltas: u64,
    /// Messages refused by the decoder, all streams.
    pub decode_errors: u64,
    /// Messages dropped because the station could not keep up.
    pub dropped_overload: u64,
    /// The last problem, for the UI.
    pub last_error: Option<String>,
    /// Messages refused by the defences that hold with or without keys.
    pub refused: Refusals,
    /// Set while two robots (two Zenoh sessions) answer for this robot id.
    pub conflict: Option<IdConflict>,
    /// Times the robot's clock jumped forward and the station followed it.
    pub clock_jumps: u64,
}

/// Messages refused and counted rather than trusted, per reason (each counter saturates).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Refusals {
    /// A new epoch (or different info) that the robot's own `info` answer did not confirm: one
    /// stray message cannot detach a robot.
    pub unconfirmed_epoch: u64,
    /// Pose, scan, odometry or path stamps far in the future of the robot's clock.
    pub future_stamps: u64,
    /// Map updates or scans that would grow the robot's map beyond its cap (tiles or extent).
    pub map_cap: u64,
    /// Map deltas with more tiles than one message may carry.
    pub tiles_per_message: u64,
    /// Messages dropped because this robot already had too many bytes queued.
    pub queue_bytes: u64,
    /// Query replies on another key than the one asked.
    pub wrong_reply_key: u64,
    /// Map data ignored while two robots claim this id with the same epoch.
    pub conflicting: u64,
}

impl Refusals {
    /// All of them.
    pub fn total(&self) -> u64 {
        [
            self.unconfirmed_epoch,
            self.future_stamps,
            self.map_cap,
            self.tiles_per_message,
            self.queue_bytes,
            self.wrong_reply_key,
            self.conflicting,
        ]
        .iter()
        .fold(0u64, |a, b| a.saturating_add(*b))
    }
}

/// Two (or more) Zenoh sessions answered the station's `info` query for one robot id.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct IdConflict {
    /// How many answered.
    pub claimants: usize,
    /// The epochs they announced, sorted.
    pub epochs: Vec<u64>,
}

impl IdConflict {
    /// True when two claimants share an epoch: their map messages cannot be told apart.
    pub fn indistinguishable(&self) -> bool {
        self.epochs.len() < self.claimants
    }

    /// For the operator.
    pub fn describe(&self) -> String {
        let epochs: Vec<String> = self.epochs.iter().map(u64::to_string).collect();
        format!(
            "{} robots claim this id (epochs {})",
            self.claimants,
            epochs.join(", ")
        )
    }
}

/// Adds one, saturating (counters fed by the network never wrap or panic).
pub fn bump(counter: &mut u64) {
    *counter = counter.saturating_add(1);
}

impl LinkHealth {
    /// The counters of a stream (created on first use).
    pub fn stream_mut(&mut self, stream: Stream) -> &mut StreamHealth {
        self.streams.entry(stream).or_default()
    }

    /// The counters of a stream, if anything arrived on it.
    pub fn stream(&self, stream: Stream) -> Option<&StreamHealth> {
        self.streams.get(&stream)
    }

    /// Bytes per second over every stream.
    pub fn bytes_per_s(&self, now: Instant) -> f64 {
        self.streams
            .values()
            .fold(0.0, |acc, s| acc + s.bytes_per_s(now))
    }

    /// A plain, serialisable copy of the numbers at `now`.
    pub fn summary(&self, now: Instant) -> HealthSummary {
        HealthSummary {
            present: self.present,
            presence_changes: self.presence_changes,
            bytes_per_s: self.bytes_per_s(now),
            resyncs: self.resyncs,
            snapshots_applied: self.snapshots_applied,
            deltas_applied: self.deltas_applied,
            stale_deltas: self.stale_deltas,
            decode_errors: self.decode_errors,
            dropped_overload: self.dropped_overload,
            last_error: self.last_error.clone(),
            refused: self.refused.clone(),
            conflict: self.conflict.clone(),
            clock_jumps: self.clock_jumps,
            streams: self
                .streams
                .iter()
                .map(|(s, h)| {
                    (
                        s.label().to_string(),
                        StreamSummary {
                            messages: h.messages,
                            bytes: h.bytes,
                            decode_errors: h.decode_errors,
                            age_s: h.age(now).map(|d| d.as_secs_f64()),
                            rate_hz: h.rate_hz(now),
                            bytes_per_s: h.bytes_per_s(now),
                        },
                    )
                })
                .collect(),
        }
    }
}

/// Serialisable per-stream numbers.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StreamSummary {
    /// Messages received.
    pub messages: u64,
    /// Bytes received.
    pub bytes: u64,
    /// Messages refused by the decoder.
    pub decode_errors: u64,
    /// Seconds since the last message.
    pub age_s: Option<f64>,
    /// Messages per second (last 5 s).
    pub rate_hz: f64,
    /// Bytes per second (last 5 s).
    pub bytes_per_s: f64,
}

/// Serialisable link health of one robot.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HealthSummary {
    /// Liveliness token visible.
    pub present: bool,
    /// Presence changes.
    pub presence_changes: u64,
    /// Bytes per second, all streams.
    pub bytes_per_s: f64,
    /// Resyncs started.
    pub resyncs: u64,
    /// Snapshots applied.
    pub snapshots_applied: u64,
    /// Deltas applied.
    pub deltas_applied: u64,
    /// Deltas ignored as already applied.
    pub stale_deltas: u64,
    /// Decoder refusals.
    pub decode_errors: u64,
    /// Messages dropped by an overloaded station.
    pub dropped_overload: u64,
    /// Last problem.
    pub last_error: Option<String>,
    /// Messages refused by the link defences, per reason.
    pub refused: Refusals,
    /// Two robots claiming this id, if so.
    pub conflict: Option<IdConflict>,
    /// Clock jumps followed.
    pub clock_jumps: u64,
    /// Per stream, by key suffix.
    pub streams: BTreeMap<String, StreamSummary>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_cover_the_window_only() {
        let t0 = Instant::now();
        let mut s = StreamHealth::default();
        for k in 0..30 {
            s.record(t0 + Duration::from_millis(k * 333), 100);
        }
        let now = t0 + Duration::from_millis(29 * 333);
        assert!((s.rate_hz(now) - 3.0).abs() < 0.25, "{}", s.rate_hz(now));
        assert!((s.bytes_per_s(now) - 300.0).abs() < 25.0);
        assert_eq!(s.messages, 30);
        let later = now + Duration::from_secs(10);
        assert_eq!(s.rate_hz(later), 0.0);
        assert_eq!(s.age(later), Some(Duration::from_secs(10)));
    }
}
