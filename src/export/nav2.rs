//! nav2 / ROS `map_server` maps: YAML metadata + PGM image, trinary.
//!
//! Out: pixel 254 = free (belief < 0), 0 = occupied (belief > 0), 205 = unknown (belief 0);
//! `origin` is the map-frame position of the lower-left pixel's lower-left corner, yaw 0; `negate 0`.
//!
//! Thresholds: we write `occupied_thresh: 0.65` and `free_thresh: 0.196`, not nav2's default 0.25.
//! In trinary maps the pixel values are fixed, and a loader computes `occ = (255 − p) / 255`: the
//! unknown grey 205 gives 0.196, which a `free_thresh` of 0.25 would read as FREE (nav2 fixed this in
//! its saver, navigation2 PR #5278, by writing 0.196 as ROS 1 always did). An unknown area read as
//! free is the one error a rescue map must not make.
//!
//! In: any nav2 map (PGM P5/P2 or PNG; trinary, scale or raw modes read through the thresholds) as an
//! [`OccupancyMap`], which converts to a belief grid (occupied = +max, free = −max).

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::mapping::grid::BeliefGrid;
pub use crate::mapping::occupancy::OccupancyMap;

/// Pixel value of a free cell.
pub const PGM_FREE: u8 = 254;
/// Pixel value of an occupied cell.
pub const PGM_OCCUPIED: u8 = 0;
/// Pixel value of an unknown cell.
pub const PGM_UNKNOWN: u8 = 205;
/// Occupied threshold we write.
pub const OCCUPIED_THRESH: f64 = 0.65;
/// Free threshold we write (see module docs for why not 0.25).
pub const FREE_THRESH: f64 = 0.196;

/// Errors reading or writing nav2 maps.
#[derive(Debug, thiserror::Error)]
pub enum Nav2Error {
    /// File system trouble.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// A YAML line or value we cannot use.
    #[error("{path}:{line}: {what}")]
    Yaml {
        /// The YAML file.
        path: PathBuf,
        /// 1-based line (0 = whole file).
        line: usize,
        /// What is wrong.
        what: String,
    },
    /// The image is not a readable map image.
    #[error("{path}: {what}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// Nothing to export.
    #[error("the grid is empty: nothing to write")]
    Empty,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> Nav2Error + '_ {
    move |source| Nav2Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `yaml_path` and the PGM beside it (same stem, `.pgm`). Returns the PGM path.
pub fn write_map_yaml(grid: &BeliefGrid, yaml_path: &Path) -> Result<PathBuf, Nav2Error> {
    let map = OccupancyMap::from_grid(grid).ok_or(Nav2Error::Empty)?;
    write_occupancy_map(&map, yaml_path)
}

/// Writes an [`OccupancyMap`] as YAML + PGM. Returns the PGM path.
pub fn write_occupancy_map(map: &OccupancyMap, yaml_path: &Path) -> Result<PathBuf, Nav2Error> {
    let pgm_path = yaml_path.with_extension("pgm");
    let mut pgm = Vec::with_capacity(map.data.len() + 32);
    write!(
        pgm,
        "P5\n# rescue-station trinary map\n{} {}\n255\n",
        map.width, map.height
    )
    .map_err(io_err(&pgm_path))?;
    // PGM rows go top to bottom.
    for y in (0..map.height).rev() {
        for x in 0..map.width {
            pgm.push(match map.get(x, y) {
                Some(100) => PGM_OCCUPIED,
                Some(0) => PGM_FREE,
                _ => PGM_UNKNOWN,
            });
        }
    }
    write_atomically(&pgm_path, &pgm)?;
    let image_name = pgm_path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "map.pgm".into());
    let yaml = format!(
        "image: {image_name}\nmode: trinary\nresolution: {}\norigin: [{}, {}, 0.0]\nnegate: 0\noccupied_thresh: {OCCUPIED_THRESH}\nfree_thresh: {FREE_THRESH}\n",
        map.resolution, map.origin.0, map.origin.1
    );
    write_atomically(yaml_path, yaml.as_bytes())?;
    Ok(pgm_path)
}

fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), Nav2Error> {
    crate::session::fsutil::write_atomic(path, bytes).map_err(io_err(path))
}

/// Reads a nav2 map YAML and its image.
pub fn read_map_yaml(yaml_path: &Path) -> Result<OccupancyMap, Nav2Error> {
    let text = fs::read_to_string(yaml_path).map_err(io_err(yaml_path))?;
    let yaml_err = |line: usize, what: String| Nav2Error::Yaml {
        path: yaml_path.to_path_buf(),
        line,
        what,
    };
    let mut image = None;
    let mut resolution = None;
    let mut origin = None;
    let mut negate = false;
    let mut occ_t = OCCUPIED_THRESH;
    let mut free_t = FREE_THRESH;
    let mut mode = "trinary".to_string();
    for (n, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let Some((key, value)) = line.split_once(':') else {
            return Err(yaml_err(
                n + 1,
                format!("expected `key: value`, got `{line}`"),
            ));
        };
        let value = value.trim().trim_matches(|c| c == '"' || c == '\'');
        let num = |v: &str| {
            v.trim().parse::<f64>().map_err(|_| {
                yaml_err(
                    n + 1,
                    format!("`{}` is not a number for `{}`", v.trim(), key.trim()),
                )
            })
        };
        match key.trim() {
            "image" => image = Some(value.to_string()),
            "resolution" => resolution = Some(num(value)?),
            "origin" => {
                let inner = value.trim_start_matches('[').trim_end_matches(']');
                let parts: Vec<&str> = inner.split(',').collect();
                if parts.len() != 3 {
                    return Err(yaml_err(
                        n + 1,
                        format!("origin needs [x, y, yaw], got `{value}`"),
                    ));
                }
                let (x, y, yaw) = (num(parts[0])?, num(parts[1])?, num(parts[2])?);
                if yaw.abs() > 1e-9 {
                    tracing::warn!(
                        "{}: origin yaw {yaw} is ignored (map drawn axis-aligned)",
                        yaml_path.display()
                    );
                }
                origin = Some((x, y));
            }
            "negate" => negate = num(value)? != 0.0,
            "occupied_thresh" => occ_t = num(value)?,
            "free_thresh" => free_t = num(value)?,
            "mode" => mode = value.to_string(),
            _ => {}
        }
    }
    let image = image.ok_or_else(|| yaml_err(0, "missing `image`".into()))?;
    let resolution = resolution.ok_or_else(|| yaml_err(0, "missing `resolution`".into()))?;
    if !(resolution.is_finite() && resolution > 0.0) {
        return Err(yaml_err(
            0,
            format!("resolution {resolution} must be positive"),
        ));
    }
    let origin = origin.ok_or_else(|| yaml_err(0, "missing `origin`".into()))?;
    let image_path = yaml_path.parent().unwrap_or(Path::new(".")).join(&image);
    let (width, height, pixels) = read_grey_image(&image_path)?;
    let trinary = mode == "trinary";
    let mut data = vec![-1i8; pixels.len()];
    for y in 0..height {
        for x in 0..width {
            // Image rows go top-down; OccupancyMap rows bottom-up.
            let src = ((height - 1 - y) as usize) * width as usize + x as usize;
            let dst = y as usize * width as usize + x as usize;
            let (Some(&p), Some(d)) = (pixels.get(src), data.get_mut(dst)) else {
                continue;
            };
            let shade = f64::from(p) / 255.0;
            let occ = if negate { shade } else { 1.0 - shade };
            *d = if occ > occ_t {
                100
            } else if occ < free_t && !(trinary && p == PGM_UNKNOWN) {
                0
            } else if trinary || mode != "scale" {
                -1
            } else {
                (((occ - free_t) / (occ_t - free_t)) * 100.0).clamp(1.0, 99.0) as i8
            };
        }
    }
    Ok(OccupancyMap {
        resolution,
        origin,
        width,
        height,
        data,
    })
}

/// Reads a PGM (P5 8-bit or P2) or a PNG as grey levels, rows top-down.
fn read_grey_image(path: &Path) -> Result<(u32, u32, Vec<u8>), Nav2Error> {
    let bytes = fs::read(path).map_err(io_err(path))?;
    let img_err = |what: String| Nav2Error::Image {
        path: path.to_path_buf(),
        what,
    };
    if bytes.starts_with(b"P5") || bytes.starts_with(b"P2") {
        let ascii = bytes.starts_with(b"P2");
        // Header: magic, width, height, maxval, separated by whitespace, with # comments.
        let mut fields = Vec::new();
        let mut pos = 2;
        while fields.len() < 3 {
            while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
                pos += 1;
            }
            if pos < bytes.len() && bytes[pos] == b'#' {
                while pos < bytes.len() && bytes[pos] != b'\n' {
                    pos += 1;
                }
                continue;
            }
            let start = pos;
            while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
                pos += 1;
            }
            let tok = std::str::from_utf8(bytes.get(start..pos).unwrap_or_default()).unwrap_or("");
            let v: u32 = tok
                .parse()
                .map_err(|_| img_err(format!("bad PGM header field `{tok}`")))?;
            fields.push(v);
        }
        let (w, h, maxval) = (fields[0], fields[1], fields[2]);
        if w == 0 || h == 0 || u64::from(w) * u64::from(h) > 1 << 30 || maxval == 0 || maxval > 255
        {
            return Err(img_err(format!("unsupported PGM {w}×{h} maxval {maxval}")));
        }
        let n = w as usize * h as usize;
        let scale = |v: u32| ((v * 255 + maxval / 2) / maxval).min(255) as u8;
        let pixels = if ascii {
            let text = std::str::from_utf8(bytes.get(pos..).unwrap_or_default())
                .map_err(|_| img_err("P2 data is not text".into()))?;
            let vals: Result<Vec<u8>, _> = text
                .split_ascii_whitespace()
                .take(n)
                .map(|t| t.parse::<u32>().map(scale))
                .collect();
            vals.map_err(|_| img_err("bad P2 pixel".into()))?
        } else {
            let data = bytes.get(pos + 1..pos + 1 + n).ok_or_else(|| {
                img_err(format!(
                    "PGM data truncated: {} bytes for {w}×{h}",
                    bytes.len().saturating_sub(pos + 1)
                ))
            })?;
            data.iter().map(|&v| scale(u32::from(v))).collect()
        };
        if pixels.len() != n {
            return Err(img_err(format!(
                "PGM has {} pixels, expected {n}",
                pixels.len()
            )));
        }
        return Ok((w, h, pixels));
    }
    let img = image::load_from_memory(&bytes)
        .map_err(|e| img_err(format!("not a PGM or PNG map image: {e}")))?;
    let grey = img.to_luma8();
    Ok((grey.width(), grey.height(), grey.into_raw()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::grid::CellIndex;

    #[test]
    fn write_read_round_trip_keeps_cell_classes() {
        let dir = tempfile::tempdir().unwrap();
        let mut g = BeliefGrid::new(0.25).unwrap();
        g.set(CellIndex::new(-3, 2), 40);
        g.set(CellIndex::new(5, -1), -10);
        g.set(CellIndex::new(0, 0), -250);
        let yaml = dir.path().join("out.yaml");
        let pgm = write_map_yaml(&g, &yaml).unwrap();
        assert!(pgm.ends_with("out.pgm"));
        let text = fs::read_to_string(&yaml).unwrap();
        assert!(text.contains("image: out.pgm") && text.contains("negate: 0"));
        assert!(text.contains("origin: [-0.75, -0.25, 0.0]"), "{text}");
        let m = read_map_yaml(&yaml).unwrap();
        assert_eq!((m.width, m.height), (9, 4));
        let back = m.to_grid(250).unwrap();
        let (lo, hi) = g.known_bounds().unwrap();
        for j in lo.j..=hi.j {
            for i in lo.i..=hi.i {
                let c = CellIndex::new(i, j);
                assert_eq!(g.get(c).signum(), back.get(c).signum(), "{c:?}");
            }
        }
    }

    #[test]
    fn unknown_grey_is_never_read_as_free() {
        let dir = tempfile::tempdir().unwrap();
        let yaml = dir.path().join("m.yaml");
        fs::write(dir.path().join("m.pgm"), b"P5 3 1 255\n\xcd\xfe\x00").unwrap();
        // nav2's old default threshold: 205 must still be unknown in trinary mode.
        fs::write(&yaml, "image: m.pgm\nmode: trinary\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.25\n").unwrap();
        let m = read_map_yaml(&yaml).unwrap();
        assert_eq!(m.data, vec![-1, 0, 100]);
    }

    #[test]
    fn bad_files_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let yaml = dir.path().join("bad.yaml");
        fs::write(&yaml, "image: x.pgm\nresolution: fast\n").unwrap();
        let e = read_map_yaml(&yaml).unwrap_err().to_string();
        assert!(e.contains("bad.yaml:2") && e.contains("fast"), "{e}");
        fs::write(&yaml, "image: x.pgm\nresolution: 0.1\norigin: [0,0,0]\n").unwrap();
        fs::write(dir.path().join("x.pgm"), b"P5 100 100 255\n\x00\x00").unwrap();
        let e = read_map_yaml(&yaml).unwrap_err().to_string();
        assert!(e.contains("truncated"), "{e}");
    }
}
