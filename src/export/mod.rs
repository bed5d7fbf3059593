//! Everything written for people and tools outside the station: the rescue team's PDF briefing and
//! annotated PNG, the RoboCup Rescue GeoTIFF with its world file and victims CSV, and nav2 maps.
//!
//! Every export draws one [`briefing::ExportModel`] (built from a session or a mapping run), so they
//! can never disagree. All entry points are plain functions taking the model, options and a progress
//! callback `&mut dyn FnMut(f32)` (fraction done, 0 to 1; pass `&mut |_| {}` when not needed), and
//! are safe to run on a worker thread.

pub mod briefing;
pub mod canvas;
pub mod csv;
pub mod fonts;
pub mod geotiff;
pub mod mappage;
pub mod nav2;
pub mod pdf;
pub mod png;
pub mod raster;
pub mod review;
pub mod symbols;

use std::path::{Path, PathBuf};
use std::str::FromStr;

pub use briefing::{ExportModel, LayerChoice};

/// Errors of every export.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// File system trouble.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// A map layer that cannot be used.
    #[error("map layer {layer}: {what}")]
    Layer {
        /// Which layer.
        layer: String,
        /// What is wrong.
        what: String,
    },
    /// The embedded fonts did not parse (a broken build, never user data).
    #[error("the embedded DejaVu fonts could not be read")]
    Font,
    /// The PDF library refused the document.
    #[error("cannot build the PDF: {0}")]
    Pdf(String),
    /// Image encoding failed.
    #[error("cannot encode the {what}")]
    Image {
        /// Which image.
        what: &'static str,
        /// The error.
        source: image::ImageError,
    },
    /// TIFF encoding failed.
    #[error("cannot encode the GeoTIFF {path}")]
    Tiff {
        /// The file.
        path: PathBuf,
        /// The error.
        source: tiff::TiffError,
    },
    /// nav2 map writing failed.
    #[error(transparent)]
    Nav2(#[from] nav2::Nav2Error),
    /// An option out of range.
    #[error("{0}")]
    Invalid(String),
}

/// Writes a file atomically, naming it in the error.
pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    crate::session::fsutil::write_atomic(path, bytes).map_err(|source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Paper size of the PDF briefing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Paper {
    /// ISO A4, 210 × 297 mm.
    #[default]
    A4,
    /// US Letter, 8.5 × 11 in.
    Letter,
}

impl Paper {
    /// Portrait width and height in PDF points (1/72 in).
    pub fn size_pt(self) -> (f32, f32) {
        match self {
            Paper::A4 => (595.276, 841.89),
            Paper::Letter => (612.0, 792.0),
        }
    }

    /// "A4" or "Letter".
    pub fn label(self) -> &'static str {
        match self {
            Paper::A4 => "A4",
            Paper::Letter => "Letter",
        }
    }
}

impl FromStr for Paper {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "a4" => Ok(Paper::A4),
            "letter" | "us-letter" => Ok(Paper::Letter),
            other => Err(format!("unknown paper size `{other}` (use a4 or letter)")),
        }
    }
}

/// Which files [`export_all`] writes. `None` skips an output.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ExportTargets {
    /// PDF briefing.
    pub pdf: Option<PathBuf>,
    /// Annotated PNG map page.
    pub png: Option<PathBuf>,
    /// RoboCup GeoTIFF: a `.tif` path, or an existing directory to write
    /// `<competition>_<team>_<mission>.tif` into; `.tfw` and `_victims.csv` go beside it.
    pub geotiff: Option<PathBuf>,
    /// nav2 map_server YAML (the PGM goes beside it).
    pub map_yaml: Option<PathBuf>,
    /// League victims CSV at an explicit path.
    pub victims_csv: Option<PathBuf>,
    /// PDF paper size.
    pub paper: Paper,
    /// Pixels per map cell for the PNG and GeoTIFF (defaults: see each exporter).
    pub pixels_per_cell: Option<u32>,
    /// Routes CSV (`victim,reachable,length_m`).
    pub routes_csv: Option<PathBuf>,
    /// Add the searched-area page to the PDF.
    pub coverage_page: bool,
}

impl ExportTargets {
    /// True when nothing is requested.
    pub fn is_empty(&self) -> bool {
        self.pdf.is_none()
            && self.png.is_none()
            && self.geotiff.is_none()
            && self.map_yaml.is_none()
            && self.victims_csv.is_none()
            && self.routes_csv.is_none()
    }
}

/// Writes every requested output; returns the files written. Progress is split evenly between the
/// outputs. Stops at the first failure (files already written stay).
pub fn export_all(
    model: &ExportModel,
    targets: &ExportTargets,
    progress: &mut dyn FnMut(f32),
) -> Result<Vec<PathBuf>, ExportError> {
    let jobs = [
        targets.pdf.is_some(),
        targets.png.is_some(),
        targets.geotiff.is_some(),
        targets.map_yaml.is_some(),
        targets.victims_csv.is_some(),
        targets.routes_csv.is_some(),
    ]
    .iter()
    .filter(|&&b| b)
    .count()
    .max(1) as f32;
    let mut done = 0.0f32;
    let mut written = Vec::new();
    let step = |done: f32, f: f32, progress: &mut dyn FnMut(f32)| {
        progress((done + f.clamp(0.0, 1.0)) / jobs)
    };
    if let Some(path) = &targets.pdf {
        let opts = pdf::PdfOptions {
            paper: targets.paper,
            coverage_page: targets.coverage_page,
        };
        pdf::write_pdf(model, &opts, path, &mut |f| step(done, f, progress))?;
        written.push(path.clone());
        done += 1.0;
    }
    if let Some(path) = &targets.png {
        let opts = png::PngOptions {
            pixels_per_cell: targets.pixels_per_cell,
        };
        png::write_png(model, &opts, path, &mut |f| step(done, f, progress))?;
        written.push(path.clone());
        done += 1.0;
    }
    if let Some(path) = &targets.geotiff {
        let opts = geotiff::GeotiffOptions {
            pixels_per_cell: targets.pixels_per_cell,
        };
        let files = geotiff::write_geotiff(model, &opts, path, &mut |f| step(done, f, progress))?;
        written.extend([files.tif, files.tfw, files.victims_csv]);
        done += 1.0;
    }
    if let Some(path) = &targets.map_yaml {
        let pgm = nav2::write_map_yaml(&model.grid, path)?;
        written.extend([path.clone(), pgm]);
        done += 1.0;
        step(done, 0.0, progress);
    }
    if let Some(path) = &targets.victims_csv {
        csv::write_victims_csv(model, path)?;
        written.push(path.clone());
        done += 1.0;
        step(done, 0.0, progress);
    }
    if let Some(path) = &targets.routes_csv {
        csv::write_routes_csv(model, path)?;
        written.push(path.clone());
        done += 1.0;
        step(done, 0.0, progress);
    }
    progress(1.0);
    Ok(written)
}
