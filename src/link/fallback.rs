//! The station's fallback mapper for one layer of one live robot: the corrected mapper, the path
//! of the poses it placed the scans at, and the pacing of `graph` redraws, which run off the
//! thread that holds the station's state (see [`crate::link::StationLink`]).

use std::sync::mpsc::{self, Receiver, Sender};
use std::time::{Duration, Instant};

use crate::mapping::grid::BeliefGrid;
use crate::mapping::scan::LaserScan;
use crate::mapping::scanmatch::{
    CorrectedMapper, CorrectionStats, PoseCorrection, RebuildJob, RebuiltGrid, ScanOutcome,
};
use crate::mapping::trajectory::Trajectory;

/// Live `graph`: the belief grid is redrawn from the optimised poses at most this often (each
/// redraw maps every scan so far again, on the rebuild thread), so a closure shows within about
/// this long plus the redraw itself.
pub const LIVE_REBUILD_INTERVAL: Duration = Duration::from_secs(1);

/// A fallback layer's mapper and what goes with it.
#[derive(Clone, Debug)]
pub struct FallbackLayer {
    mapper: CorrectedMapper,
    /// Where the mapper placed each scan (only kept when a correction is on: otherwise the
    /// robot's own path is the truth).
    path: Trajectory,
    /// `graph`: the pose graph's σ (m) of the first poses of `path`, as of the last redraw.
    position_sigmas: Vec<f64>,
    /// A redraw is out on the rebuild thread.
    rebuild_in_flight: bool,
    /// When the last redraw was handed out.
    last_rebuild: Option<Instant>,
}

impl FallbackLayer {
    /// A layer around a fresh mapper.
    pub fn new(mapper: CorrectedMapper) -> Self {
        Self {
            mapper,
            path: Trajectory::new(),
            position_sigmas: Vec::new(),
            rebuild_in_flight: false,
            last_rebuild: None,
        }
    }

    /// The mapper.
    pub fn mapper(&self) -> &CorrectedMapper {
        &self.mapper
    }

    /// The belief grid.
    pub fn grid(&self) -> &BeliefGrid {
        self.mapper.grid()
    }

    /// The correction's counts.
    pub fn stats(&self) -> &CorrectionStats {
        self.mapper.stats()
    }

    /// The poses the scans were mapped at, when a pose correction is on (`graph`: the optimised
    /// ones as of the last redraw, then the newer scans'); `None` without a correction.
    pub fn corrected_path(&self) -> Option<&Trajectory> {
        (self.mapper.mode() != PoseCorrection::None).then_some(&self.path)
    }

    /// Bumped when the grid (and the corrected path) was replaced by a redraw: a copy must be
    /// taken whole, not by tile versions.
    pub fn generation(&self) -> u64 {
        self.mapper.grid_generation()
    }

    /// Corrects and maps one scan.
    pub fn insert_scan(&mut self, scan: &LaserScan) -> ScanOutcome {
        let generation = self.mapper.grid_generation();
        let outcome = self.mapper.insert_scan(scan);
        if self.mapper.grid_generation() != generation {
            // The mapper drew its map again while inserting (`graph` mapping its warm-up again):
            // the path is its poses again, this scan's with them.
            self.path_from_graph();
        } else if self.mapper.mode() != PoseCorrection::None && outcome.insert.scans_rejected == 0 {
            // A scan the mapper refused (an absurd pose) is not on the path, as it is not in the
            // map.
            self.path.push(scan.timestamp, outcome.pose);
        }
        outcome
    }

    /// A redraw to run elsewhere, when the graph moved, none is out and the last one was handed
    /// out at least [`LIVE_REBUILD_INTERVAL`] ago.
    pub fn take_rebuild_job(&mut self, now: Instant) -> Option<RebuildJob> {
        let due = self
            .last_rebuild
            .is_none_or(|t| now.saturating_duration_since(t) >= LIVE_REBUILD_INTERVAL);
        if self.rebuild_in_flight || !due || !self.mapper.needs_rebuild() {
            return None;
        }
        let job = self.mapper.rebuild_job()?;
        self.rebuild_in_flight = true;
        self.last_rebuild = Some(now);
        Some(job)
    }

    /// Installs a redraw made from [`FallbackLayer::take_rebuild_job`]; the path becomes the
    /// optimised one. False when the grid was not for this mapper.
    pub fn install(&mut self, rebuilt: RebuiltGrid) -> bool {
        self.rebuild_in_flight = false;
        if !self.mapper.install(rebuilt) {
            return false;
        }
        self.path_from_graph();
        true
    }

    /// A redraw went missing (its thread is gone): allow the next one.
    pub fn rebuild_lost(&mut self) {
        self.rebuild_in_flight = false;
    }

    /// Ends the run: the final optimisation and redraw on this thread (for headless use, where
    /// no window waits), and the final path.
    pub fn finish(&mut self) {
        self.mapper.finish();
        self.path_from_graph();
    }

    /// `graph`: the path becomes the current optimised poses, with the pose graph's account of
    /// how sure each is (a few milliseconds at building scale, once per redraw); nothing in
    /// other modes.
    fn path_from_graph(&mut self) {
        if let Some(poses) = self.mapper.trajectory() {
            self.path = poses.into_iter().collect();
            self.position_sigmas = self.mapper.position_sigmas_m();
        }
    }

    /// `graph`: the pose graph's σ (m) of the path's poses as of the last redraw (the poses
    /// mapped since have none yet); empty in the other modes.
    pub fn position_sigmas(&self) -> &[f64] {
        &self.position_sigmas
    }
}

/// The rebuild thread: redraws `graph` layers from their optimised poses, so the thread that holds
/// a live state's lock (and a GUI waiting for it) never waits for a whole map to be drawn again.
/// Each job carries a ticket `K` saying whose it is.
pub struct Rebuilder<K> {
    jobs: Option<Sender<(K, RebuildJob)>>,
    done: Receiver<(K, RebuiltGrid)>,
    out: Vec<K>,
}

impl<K: Clone + PartialEq + Send + 'static> Rebuilder<K> {
    /// Starts the thread; if it cannot start, jobs run on the caller's thread instead.
    pub fn start() -> Self {
        let (jobs, job_rx) = mpsc::channel::<(K, RebuildJob)>();
        let (done_tx, done) = mpsc::channel();
        let spawned = std::thread::Builder::new()
            .name("map-rebuild".into())
            .spawn(move || {
                for (ticket, job) in job_rx {
                    if done_tx.send((ticket, job.run())).is_err() {
                        break;
                    }
                }
            });
        let jobs = match spawned {
            Ok(_) => Some(jobs),
            Err(e) => {
                tracing::error!(
                    "cannot start the map rebuild thread ({e}): graph maps redraw on the link's thread"
                );
                None
            }
        };
        Self {
            jobs,
            done,
            out: Vec::new(),
        }
    }

    /// Redraws handed to the thread and not yet back through [`Rebuilder::done`].
    pub fn pending(&self) -> usize {
        self.out.len()
    }

    /// The redraws finished since the last call; `None` for one that was lost with the thread.
    pub fn done(&mut self) -> Vec<(K, Option<RebuiltGrid>)> {
        let mut finished = Vec::new();
        loop {
            match self.done.try_recv() {
                Ok((ticket, grid)) => {
                    self.out.retain(|t| *t != ticket);
                    finished.push((ticket, Some(grid)));
                }
                Err(mpsc::TryRecvError::Empty) => break,
                Err(mpsc::TryRecvError::Disconnected) => {
                    // The thread is gone (it panicked): what it had is lost, later jobs run here.
                    if self.jobs.take().is_some() {
                        tracing::error!(
                            "the map rebuild thread stopped: graph maps redraw on the link's thread"
                        );
                    }
                    finished.extend(self.out.drain(..).map(|t| (t, None)));
                    break;
                }
            }
        }
        finished
    }

    /// Hands a redraw to the thread; when it cannot take it, the job runs here and its result
    /// comes straight back.
    pub fn submit(&mut self, ticket: K, job: RebuildJob) -> Option<(K, Option<RebuiltGrid>)> {
        let job = match &self.jobs {
            Some(tx) => match tx.send((ticket.clone(), job)) {
                Ok(()) => {
                    self.out.push(ticket);
                    return None;
                }
                Err(mpsc::SendError((_, job))) => {
                    self.jobs = None;
                    job
                }
            },
            None => job,
        };
        Some((ticket, Some(job.run())))
    }
}
