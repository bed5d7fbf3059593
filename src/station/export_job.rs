//! Exports from the station window: what the operator asked for ([`ExportRequest`]) and the job
//! that writes it on a worker thread with progress ([`ExportJob`]), so the map keeps updating while
//! a large PDF or GeoTIFF is written. No GUI types in here.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc::{self, Receiver, TryRecvError};

use chrono::{DateTime, Utc};

use crate::export::{ExportModel, ExportTargets, LayerChoice, Paper, export_all};
use crate::mapping::routes::RouteConfig;
use crate::session::Session;

/// What the export dialog asks for.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportRequest {
    /// Folder the files go into.
    pub dir: PathBuf,
    /// File name stem for the PDF, PNG and nav2 map (the GeoTIFF takes the RoboCup name).
    pub base: String,
    /// PDF briefing.
    pub pdf: bool,
    /// Annotated PNG map page.
    pub png: bool,
    /// RoboCup GeoTIFF with world file and victims CSV.
    pub geotiff: bool,
    /// nav2 map_server YAML + PGM.
    pub nav2: bool,
    /// Paper of the PDF.
    pub paper: Paper,
    /// The PDF's searched-area page.
    pub coverage_page: bool,
    /// Routes CSV (`<base>_routes.csv`).
    pub routes_csv: bool,
    /// Clearance the routes keep, metres.
    pub route_clearance_m: f64,
}

impl ExportRequest {
    /// The default request: everything, into `dir`, named after the mission.
    pub fn new(dir: PathBuf, mission_name: &str) -> Self {
        Self {
            dir,
            base: file_stem_for(mission_name),
            pdf: true,
            png: true,
            geotiff: true,
            nav2: false,
            paper: Paper::A4,
            coverage_page: true,
            routes_csv: true,
            route_clearance_m: crate::mapping::routes::DEFAULT_CLEARANCE_M,
        }
    }

    /// The files to write, or why the request cannot be done.
    pub fn targets(&self) -> Result<ExportTargets, String> {
        if !self.dir.is_dir() {
            return Err(format!("{} is not a folder", self.dir.display()));
        }
        let base = file_stem_for(&self.base);
        let t = ExportTargets {
            pdf: self.pdf.then(|| self.dir.join(format!("{base}.pdf"))),
            png: self.png.then(|| self.dir.join(format!("{base}.png"))),
            geotiff: self.geotiff.then(|| self.dir.clone()),
            map_yaml: self.nav2.then(|| self.dir.join(format!("{base}.yaml"))),
            victims_csv: None,
            paper: self.paper,
            pixels_per_cell: None,
            routes_csv: self
                .routes_csv
                .then(|| self.dir.join(format!("{base}_routes.csv"))),
            coverage_page: self.coverage_page,
        };
        if t.is_empty() {
            return Err("choose at least one output".into());
        }
        Ok(t)
    }
}

/// A file-name-safe stem: letters, digits, `-` and `_` kept, runs of anything else become `_`.
pub fn file_stem_for(name: &str) -> String {
    let mut out = String::new();
    for c in name.trim().chars() {
        if c.is_alphanumeric() || c == '-' || c == '_' {
            out.push(c);
        } else if !out.ends_with('_') {
            out.push('_');
        }
    }
    let out = out.trim_matches('_').to_string();
    if out.is_empty() {
        "mission".into()
    } else {
        out
    }
}

/// An export running on a worker thread.
pub struct ExportJob {
    progress: Arc<AtomicU32>,
    rx: Receiver<Result<Vec<PathBuf>, String>>,
    dir: PathBuf,
}

impl ExportJob {
    /// Starts the export. `session` is called on the worker (it encodes the map layers there, off
    /// the GUI thread); `choice` says which layer of each robot to draw (the ones shown).
    pub fn start(
        session: impl FnOnce() -> Session + Send + 'static,
        choice: LayerChoice,
        targets: ExportTargets,
        exported: DateTime<Utc>,
    ) -> Self {
        Self::start_with_routes(session, choice, targets, exported, RouteConfig::default())
    }

    /// [`ExportJob::start`] with the routes planned with `routes` (clearance).
    pub fn start_with_routes(
        session: impl FnOnce() -> Session + Send + 'static,
        choice: LayerChoice,
        targets: ExportTargets,
        exported: DateTime<Utc>,
        routes: RouteConfig,
    ) -> Self {
        let progress = Arc::new(AtomicU32::new(0));
        let (tx, rx) = mpsc::channel();
        let dir = targets
            .pdf
            .as_deref()
            .or(targets.png.as_deref())
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .or_else(|| targets.geotiff.clone())
            .unwrap_or_default();
        let p = Arc::clone(&progress);
        let spawned = std::thread::Builder::new()
            .name("export".into())
            .spawn(move || {
                let result = ExportModel::from_session(&session(), &choice, exported)
                    .and_then(|mut model| {
                        if model.route_config != routes {
                            model.plan_routes(routes);
                        }
                        export_all(&model, &targets, &mut |f| {
                            p.store(f.clamp(0.0, 1.0).to_bits(), Ordering::Relaxed);
                        })
                    })
                    .map_err(|e| crate::report::chain(&e));
                let _ = tx.send(result);
            });
        if let Err(e) = spawned {
            tracing::error!("cannot start the export thread: {e}");
        }
        Self { progress, rx, dir }
    }

    /// Fraction done, 0..=1.
    pub fn progress(&self) -> f32 {
        f32::from_bits(self.progress.load(Ordering::Relaxed))
    }

    /// Where the files go.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The files written (or the error), once finished.
    pub fn poll(&self) -> Option<Result<Vec<PathBuf>, String>> {
        match self.rx.try_recv() {
            Ok(r) => Some(r),
            Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => {
                Some(Err("the export thread stopped without a result".into()))
            }
        }
    }

    /// Waits for the result (tests).
    pub fn wait(self) -> Result<Vec<PathBuf>, String> {
        self.rx
            .recv()
            .unwrap_or_else(|_| Err("the export thread stopped without a result".into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::grid::{BeliefGrid, CellIndex};
    use crate::session::LayerSource;
    use crate::station::app_state::{AppState, LiveLayer};

    #[test]
    fn stems_are_safe_file_names() {
        assert_eq!(file_stem_for("Yellow arena / run 2"), "Yellow_arena_run_2");
        assert_eq!(file_stem_for("  "), "mission");
        assert_eq!(file_stem_for("Ärztehaus-3"), "Ärztehaus-3");
    }

    #[test]
    fn an_export_writes_the_chosen_files_with_progress() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = AppState::new();
        s.mission.name = "Run 1".into();
        s.mission.team = "Team".into();
        s.mission.competition = "RoboCup2026".into();
        let r = s.robot_entry("sim", "Sim");
        let mut g = BeliefGrid::new(0.25).unwrap();
        for i in 0..40 {
            g.set(CellIndex::new(i, 0), 250);
            g.set(CellIndex::new(i, 5), -250);
        }
        r.layers.push(LiveLayer::new(
            "onboard",
            LayerSource::Onboard { epoch: 1 },
            250,
            g,
        ));
        r.path
            .push(0.0, crate::mapping::geometry::Pose2::new(1.0, 1.0, 0.0));
        let now = DateTime::from_timestamp(1_760_000_000, 0).unwrap();
        s.drop_victim_at([2.0, 1.0], now).unwrap();
        let mut req = ExportRequest::new(dir.path().to_path_buf(), &s.mission.name);
        req.nav2 = true;
        let targets = req.targets().unwrap();
        let session = s.to_session();
        let job = ExportJob::start(
            move || session,
            LayerChoice::Shown(vec![("sim".into(), 0)]),
            targets,
            now,
        );
        let files = job.wait().unwrap();
        let names: Vec<String> = files
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        for want in [
            "Run_1.pdf",
            "Run_1.png",
            "Run_1.yaml",
            "Run_1.pgm",
            "Run_1_routes.csv",
        ] {
            assert!(
                names.iter().any(|n| n == want),
                "{want} missing from {names:?}"
            );
        }
        assert!(
            names.iter().any(|n| n.ends_with(".tif"))
                && names.iter().any(|n| n.ends_with("_victims.csv"))
        );
        assert!(
            std::fs::read(dir.path().join("Run_1.pdf"))
                .unwrap()
                .starts_with(b"%PDF")
        );
        assert!(image::open(dir.path().join("Run_1.png")).is_ok());
        // Start and victim lie 1 m apart just off the one free row (both within reach of it, each
        // between two equally near cells): a route along the row of 3 or 4 cells.
        let csv = std::fs::read_to_string(dir.path().join("Run_1_routes.csv")).unwrap();
        let length: f64 = csv
            .strip_prefix("victim,reachable,length_m\n1,true,")
            .and_then(|l| l.trim_end().parse().ok())
            .unwrap_or_else(|| panic!("{csv}"));
        assert!((0.74..=1.01).contains(&length), "{csv}");

        let bad = ExportRequest::new(dir.path().join("nope"), "x");
        assert!(bad.targets().unwrap_err().contains("not a folder"));
        let none = ExportRequest {
            pdf: false,
            png: false,
            geotiff: false,
            nav2: false,
            routes_csv: false,
            ..ExportRequest::new(dir.path().to_path_buf(), "x")
        };
        assert!(none.targets().is_err());
    }
}
