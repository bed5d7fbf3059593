//! Guarding against stamps far in the future: one message stamped years ahead must not become the
//! newest pose of a path (every later, true pose would then look old and be dropped) or the newest
//! sample of a transform (which prunes the history behind it).
//!
//! A robot's clock is its own (Unix time, a simulator's time running faster than real time, ROS
//! sim time starting at zero), so the station judges a stamp only against what it has seen that
//! clock do: its newest accepted stamp plus the station time elapsed since. A stamp more than
//! [`ClockConfig::max_ahead_s`] beyond that is refused and counted.
//!
//! Two real changes of the robot's clock are followed, each only once it is sustained — a steady
//! run of at least [`RUN_SAMPLES`] stamps over [`ClockConfig::confirm`], with no stamp of the old
//! clock in between (so nobody can move the clock while the robot itself keeps talking):
//! - a jump forward (NTP, a clock set right): the refused stamps agree with each other;
//! - a rewind: the stamps stay well behind the newest one, which was then the outlier (a stray
//!   stamp that arrived before the robot's first, or a robot whose clock was set back). The caller
//!   is told ([`Verdict::Rewound`]) so it can drop what the outlier left behind.

use std::time::{Duration, Instant};

/// Stamps in a run before a clock change is believed.
pub const RUN_SAMPLES: u32 = 5;

/// The guard's numbers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClockConfig {
    /// How far (s) a stamp may run ahead of the robot's clock as last seen.
    pub max_ahead_s: f64,
    /// How long a run of stamps must last before a clock change is followed.
    pub confirm: Duration,
}

impl Default for ClockConfig {
    fn default() -> Self {
        Self {
            // Below half of a transform history (10 s): even a stamp just inside the limit cannot
            // prune the samples a lookup needs.
            max_ahead_s: 5.0,
            confirm: Duration::from_secs(3),
        }
    }
}

/// What the guard made of a stamp.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Verdict {
    /// Plausible: use it.
    Accept,
    /// Too far ahead of the robot's clock: do not use it.
    Refuse {
        /// Seconds beyond the limit.
        ahead_s: f64,
    },
    /// The robot's clock really jumped forward: use the stamp, the guard follows the new clock.
    Jumped {
        /// How far (s) the clock moved.
        by_s: f64,
    },
    /// The newest stamp was an outlier (or the clock was set back): use the stamp; anything
    /// stamped after `to` plus the allowance came from the outlier and should go.
    Rewound {
        /// The clock as it is now.
        to: f64,
    },
}

impl Verdict {
    /// True unless refused.
    pub fn accepted(self) -> bool {
        !matches!(self, Verdict::Refuse { .. })
    }
}

#[derive(Clone, Copy, Debug)]
struct Run {
    since: Instant,
    newest: f64,
    samples: u32,
}

impl Run {
    /// Extends the run with `stamp` if it goes on from it (never back by more than `slack`).
    fn extend(run: Option<Run>, stamp: f64, now: Instant, slack: f64) -> Run {
        match run {
            Some(r) if stamp >= r.newest - slack => Run {
                newest: r.newest.max(stamp),
                samples: r.samples.saturating_add(1),
                ..r
            },
            _ => Run {
                since: now,
                newest: stamp,
                samples: 1,
            },
        }
    }

    fn confirmed(&self, now: Instant, confirm: Duration) -> bool {
        self.samples >= RUN_SAMPLES && now.saturating_duration_since(self.since) >= confirm
    }
}

/// One robot's clock as the station has seen it.
#[derive(Clone, Debug, Default)]
pub struct ClockGuard {
    config: ClockConfig,
    newest: Option<(f64, Instant)>,
    ahead: Option<Run>,
    behind: Option<Run>,
    /// Stamps refused.
    pub refused: u64,
    /// Forward jumps followed.
    pub jumps: u64,
    /// Rewinds followed.
    pub rewinds: u64,
}

impl ClockGuard {
    /// A guard with `config`.
    pub fn new(config: ClockConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    /// The allowance (s).
    pub fn max_ahead_s(&self) -> f64 {
        self.config.max_ahead_s
    }

    /// The latest stamp accepted now, or `None` before the first one (anything goes then).
    pub fn limit(&self, now: Instant) -> Option<f64> {
        self.newest.map(|(s, at)| {
            s + now.saturating_duration_since(at).as_secs_f64() + self.config.max_ahead_s
        })
    }

    /// Judges `stamp` arriving at `now` (the station's monotonic clock). Non-finite stamps are
    /// refused; the first finite one sets the clock.
    pub fn check(&mut self, stamp: f64, now: Instant) -> Verdict {
        let slack = self.config.max_ahead_s;
        if !stamp.is_finite() {
            self.refused = self.refused.saturating_add(1);
            return Verdict::Refuse {
                ahead_s: f64::INFINITY,
            };
        }
        let (Some(limit), Some((newest, _))) = (self.limit(now), self.newest) else {
            self.newest = Some((stamp, now));
            return Verdict::Accept;
        };
        if stamp > limit {
            self.behind = None;
            let run = Run::extend(self.ahead, stamp, now, slack);
            if run.confirmed(now, self.config.confirm) {
                self.newest = Some((run.newest, now));
                self.ahead = None;
                self.jumps = self.jumps.saturating_add(1);
                return Verdict::Jumped {
                    by_s: stamp - (limit - slack),
                };
            }
            self.ahead = Some(run);
            self.refused = self.refused.saturating_add(1);
            return Verdict::Refuse {
                ahead_s: stamp - limit,
            };
        }
        self.ahead = None;
        if stamp < newest - slack {
            let run = Run::extend(self.behind, stamp, now, slack);
            if run.confirmed(now, self.config.confirm) {
                self.newest = Some((run.newest, now));
                self.behind = None;
                self.rewinds = self.rewinds.saturating_add(1);
                return Verdict::Rewound { to: run.newest };
            }
            self.behind = Some(run);
            return Verdict::Accept;
        }
        self.behind = None;
        if stamp > newest {
            self.newest = Some((stamp, now));
        }
        Verdict::Accept
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    #[test]
    fn a_stray_future_stamp_is_refused_and_the_clock_goes_on() {
        let t0 = Instant::now();
        let wall = 1.7e9;
        let mut g = ClockGuard::default();
        assert_eq!(g.check(wall, t0), Verdict::Accept);
        assert!(!g.check(wall + 1.0e9, at(t0, 50)).accepted());
        // True stamps after the stray one are still accepted, and several strays among them
        // never make a jump while the robot keeps talking.
        for k in 1..100u64 {
            assert!(g.check(wall + 0.1 * k as f64, at(t0, 100 * k)).accepted());
            assert!(!g.check(wall + 1.0e9, at(t0, 100 * k + 50)).accepted());
        }
        assert_eq!((g.refused, g.jumps), (100, 0));
        // A fast simulated clock (10×) stamps ahead of real time, step by small step: fine.
        let mut g = ClockGuard::default();
        for k in 0..100u64 {
            assert!(
                g.check(wall + 0.3 * k as f64, at(t0, 30 * k)).accepted(),
                "{k}"
            );
        }
        // Simulated time starting at zero is not the future either.
        let mut g = ClockGuard::default();
        assert!(g.check(12.5, t0).accepted());
        assert!(g.check(12.6, at(t0, 100)).accepted());
        assert!(!g.check(f64::NAN, t0).accepted());
    }

    #[test]
    fn sustained_clock_changes_are_followed_after_the_confirmation_time() {
        let t0 = Instant::now();
        let wall = 1.7e9;
        let mut g = ClockGuard::default();
        g.check(wall, t0);
        let jumped = wall + 3600.0;
        let first = (1..60u64)
            .find(|&k| g.check(jumped + 0.1 * k as f64, at(t0, 100 * k)).accepted())
            .expect("the new clock is followed");
        assert!((30..=32).contains(&first), "after about 3 s, not {first}");
        assert_eq!(g.jumps, 1);

        // A stray stamp that came before the robot's first one: the robot's stamps are then all
        // far behind it; after the confirmation time the guard rewinds to them.
        let mut g = ClockGuard::default();
        g.check(4.0e9, t0);
        let mut rewound = None;
        for k in 1..60u64 {
            match g.check(wall + 0.1 * k as f64, at(t0, 100 * k)) {
                Verdict::Rewound { to } => {
                    rewound = Some((k, to));
                    break;
                }
                v => assert!(v.accepted()),
            }
        }
        let (k, to) = rewound.expect("rewound");
        assert!((30..=32).contains(&k), "{k}");
        assert!((to - (wall + 0.1 * k as f64)).abs() < 1e-6);
        // From then on the stray clock is gone: a stamp like it is refused.
        assert!(!g.check(4.0e9, at(t0, 100 * k + 10)).accepted());
    }
}
