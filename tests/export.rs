//! The rescue-team exports end to end: a session built in code (known free / occupied / unknown
//! cells, a path, victims with long multi-line notes, features including a hazard) is exported to
//! every format; the files are decoded and checked where the map says they must be.
//!
//! The PDF checks use poppler-utils (`pdftotext`, `pdfinfo`, `pdftoppm`), which `.ci/run` installs.
//! Set `RESCUE_EXPORT_KEEP=DIR` to keep the files of one run for looking at them.

use std::path::{Path, PathBuf};
use std::process::Command;

use chrono::{DateTime, Utc};
use image::RgbImage;
use rescue_station::export::briefing::ExportModel;
use rescue_station::export::symbols::ROUTE_COLOR;
use rescue_station::export::{ExportTargets, LayerChoice, Paper, geotiff, nav2, pdf, png};
use rescue_station::mapping::geometry::Pose2;
use rescue_station::mapping::grid::{BeliefGrid, CellIndex};
use rescue_station::mapping::trajectory::Trajectory;
use rescue_station::session::annotations::{Edit, FeatureKind, VictimStatus};
use rescue_station::session::{EncodedGrid, LayerSource, MapLayer, Mission, RobotRecord, Session};

/// A pillar believed half occupied: seed red at half intensity.
const OCC_HALF: CellIndex = CellIndex::new(41, 5);
/// A wall cell, fully occupied.
const WALL: CellIndex = CellIndex::new(47, 12);
/// Free with a weak belief.
const FREE_WEAK: CellIndex = CellIndex::new(24, 16);
/// Fully free.
const FREE_FULL: CellIndex = CellIndex::new(14, 10);
/// Inside the unexplored pocket.
const UNKNOWN: CellIndex = CellIndex::new(32, 22);

fn t(s: i64) -> DateTime<Utc> {
    DateTime::from_timestamp(1_780_000_000 + s, 0).unwrap()
}

fn long_note(n: usize) -> String {
    format!(
        "V{n}NOTE conscious, responds to voice.\nLeft leg trapped under a steel shelf; needs two people and a \
         stretcher. Dust is heavy near the door, approach from the north corridor. Second line of \
         detail for victim {n}: breathing normal, reported pain in the chest.\nEND{n}"
    )
}

/// A 12 m × 8 m room at 0.25 m: walls around, free inside, an unexplored pocket, a pillar.
// `..Mission::default()` keeps this compiling when the session format gains mission fields.
#[allow(clippy::needless_update)]
fn sample_session(victims: usize) -> Session {
    let mut g = BeliefGrid::new(0.25).unwrap();
    let v = g.begin_change();
    for j in 0..32 {
        for i in 0..48 {
            let wall = i == 0 || j == 0 || i == 47 || j == 31;
            let pocket = (30..36).contains(&i) && (20..26).contains(&j);
            let b = if wall {
                250
            } else if pocket {
                0
            } else {
                -250
            };
            g.set_in_batch(CellIndex::new(i, j), b, v);
        }
    }
    g.set_in_batch(OCC_HALF, 125, v);
    g.set_in_batch(FREE_WEAK, -100, v);
    let mut path = Trajectory::new();
    let corners = [(1.0, 1.0), (5.0, 2.0), (8.0, 5.0), (10.5, 6.5)];
    let mut ts = 0.0;
    for w in corners.windows(2) {
        let (a, b) = (w[0], w[1]);
        for k in 0..20 {
            let f = f64::from(k) / 20.0;
            path.push(
                ts,
                Pose2::new(a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f, 0.3),
            );
            ts += 0.5;
        }
    }
    path.push(ts, Pose2::new(10.5, 6.5, 0.3));
    let mut s = Session {
        mission: Mission {
            name: "Warehouse collapse, run 2".into(),
            operator: "Ana Duarte".into(),
            started: Some(t(0)),
            competition: "RoboCup 2026".into(),
            team: "Rescue Station".into(),
            ..Mission::default()
        },
        ..Session::default()
    };
    s.robots.push(RobotRecord {
        id: "sim1".into(),
        name: "Scout".into(),
        simulated: true,
        layers: vec![MapLayer {
            name: "onboard".into(),
            source: LayerSource::Onboard { epoch: 1 },
            max_belief: 250,
            grid: EncodedGrid::encode(&g),
        }],
        path,
        start: Some(Pose2::new(1.0, 1.0, 0.3)),
        position_sigmas_m: Vec::new(),
    });
    let positions = [(3.3, 5.2), (9.0, 2.0)];
    for n in 0..victims {
        let (x, y) = positions
            .get(n)
            .copied()
            .unwrap_or((1.0 + (n % 10) as f64, 1.0 + (n / 10) as f64));
        let id = s
            .annotations
            .apply(
                Edit::AddVictim {
                    x,
                    y,
                    robot_id: Some("sim1".into()),
                },
                t(60 * n as i64),
            )
            .unwrap();
        s.annotations
            .apply(
                Edit::SetNote {
                    id,
                    note: long_note(n + 1),
                },
                t(60 * n as i64 + 5),
            )
            .unwrap();
    }
    for (feature, x, y, note) in [
        (FeatureKind::Hazard, 6.0, 6.0, "gas smell, no open flame"),
        (FeatureKind::Stairs, 11.0, 7.0, "stairs down, steps missing"),
        (FeatureKind::Other("collapsed ceiling".into()), 2.0, 7.0, ""),
    ] {
        let id = s
            .annotations
            .apply(
                Edit::AddFeature {
                    feature,
                    x,
                    y,
                    robot_id: None,
                },
                t(900),
            )
            .unwrap();
        if !note.is_empty() {
            s.annotations
                .apply(
                    Edit::SetNote {
                        id,
                        note: note.into(),
                    },
                    t(901),
                )
                .unwrap();
        }
    }
    s
}

fn model(victims: usize) -> ExportModel {
    ExportModel::from_session(&sample_session(victims), &LayerChoice::Newest, t(3600)).unwrap()
}

fn keep(files: &[&Path]) {
    if let Ok(dir) = std::env::var("RESCUE_EXPORT_KEEP") {
        std::fs::create_dir_all(&dir).unwrap();
        for f in files {
            std::fs::copy(f, Path::new(&dir).join(f.file_name().unwrap())).unwrap();
        }
    }
}

fn cell_centre(m: &ExportModel, c: CellIndex) -> (f64, f64) {
    m.grid.world_from_cell(c)
}

#[test]
fn png_shows_seed_colours_at_known_cells_and_markers_where_they_are() {
    let m = model(2);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("map.png");
    let opts = png::PngOptions {
        pixels_per_cell: Some(4),
    };
    let page = png::write_png(&m, &opts, &path, &mut |_| {}).unwrap();
    keep(&[&path]);
    let img = image::open(&path).unwrap().to_rgb8();
    assert_eq!(
        (img.width(), img.height()),
        (page.page.w as u32, page.page.h as u32)
    );
    let px = |x: f64, y: f64| {
        let (cx, cy) = page.map.to_canvas(x, y);
        img.get_pixel(cx.floor() as u32, cy.floor() as u32).0
    };
    let at = |c: CellIndex| {
        let (x, y) = cell_centre(&m, c);
        px(x, y)
    };
    assert_eq!(
        at(OCC_HALF),
        [128, 0, 0],
        "half-believed occupied: red at half intensity"
    );
    assert_eq!(at(WALL), [255, 0, 0]);
    assert_eq!(at(FREE_FULL), [0, 255, 0]);
    assert_eq!(at(FREE_WEAK), [0, 102, 0], "free at 100/250");
    assert_eq!(at(UNKNOWN), [0, 0, 0]);
    // Every cell is exactly 4×4 pixels: all 16 of the pillar cell (away from grid lines) agree,
    // and the pixels just outside are free.
    let (x, y) = page.map.to_canvas(
        f64::from(OCC_HALF.i) * 0.25,
        f64::from(OCC_HALF.j + 1) * 0.25,
    );
    let (x, y) = (x as u32, y as u32);
    for dy in 0..4 {
        for dx in 0..4 {
            assert_eq!(img.get_pixel(x + dx, y + dy).0, [128, 0, 0], "({dx}, {dy})");
        }
    }
    assert_eq!(img.get_pixel(x + 4, y).0, [0, 255, 0]);
    assert_eq!(img.get_pixel(x - 1, y + 3).0, [0, 255, 0]);
    // Victim 1: the magenta ring around its position.
    let r = rescue_station::export::mappage::VICTIM_RADIUS * page.u;
    let v = &m.victims[0];
    let (cx, cy) = page.map.to_canvas(v.x, v.y);
    let ring = img.get_pixel((cx + 0.88 * r) as u32, cy as u32).0;
    assert!(
        ring[0] > 150 && ring[1] < 60 && ring[2] > 150,
        "ring {ring:?}"
    );
    let inside = img.get_pixel((cx - 0.6 * r) as u32, cy as u32).0;
    assert_eq!(inside, [255, 255, 255], "white disc around the number");
    // The number is drawn: dark ink near the centre.
    let dark = (-3i32..=3)
        .flat_map(|dx| (-3i32..=3).map(move |dy| (dx, dy)))
        .filter(|&(dx, dy)| {
            img.get_pixel((cx as i32 + dx) as u32, (cy as i32 + dy) as u32)
                .0[0]
                < 100
        })
        .count();
    assert!(dark > 5, "digit ink at the centre: {dark}");
    // The path: blue at a point on it, away from markers.
    assert_eq!(px(6.5, 3.5), rescue_station::mapping::render::PATH_BLUE);
    // Deterministic: the same model gives the same bytes.
    let (a, _) = png::render_png(&m, &opts, &mut |_| {}).unwrap();
    let (b, _) = png::render_png(&m, &opts, &mut |_| {}).unwrap();
    assert_eq!(png::encode_png(&a).unwrap(), png::encode_png(&b).unwrap());
    assert_eq!(a, img);
}

#[test]
fn geotiff_uses_the_league_colours_and_its_world_file_locates_pixels() {
    let m = model(2);
    let dir = tempfile::tempdir().unwrap();
    let opts = geotiff::GeotiffOptions::default();
    let files = geotiff::write_geotiff(&m, &opts, dir.path(), &mut |_| {}).unwrap();
    keep(&[&files.tif, &files.tfw, &files.victims_csv]);
    assert_eq!(
        files.tif.file_name().unwrap(),
        "RoboCup-2026_Rescue-Station_Warehouse-collapse-run-2.tif"
    );
    // Decoded with the tiff crate directly.
    let mut dec = tiff::decoder::Decoder::new(std::fs::File::open(&files.tif).unwrap()).unwrap();
    let (w, h) = dec.dimensions().unwrap();
    let tiff::decoder::DecodingResult::U8(raw) = dec.read_image().unwrap() else {
        panic!("expected 8-bit samples");
    };
    let img = RgbImage::from_raw(w, h, raw).unwrap();
    // World file: pixel size and the top-left pixel centre in the map frame.
    let tfw: Vec<f64> = std::fs::read_to_string(&files.tfw)
        .unwrap()
        .lines()
        .map(|l| l.trim().parse().unwrap())
        .collect();
    assert_eq!(tfw.len(), 6);
    let (a, e, c, f) = (tfw[0], tfw[3], tfw[4], tfw[5]);
    assert!(
        (a - 1.0 / 60.0).abs() < 1e-9 && (e + 1.0 / 60.0).abs() < 1e-9,
        "{tfw:?}"
    );
    let px = |x: f64, y: f64| {
        // Invert the world file: x = c + a·col, y = f + e·row (pixel centres).
        let col = ((x - c) / a).round() as u32;
        let row = ((y - f) / e).round() as u32;
        img.get_pixel(col, row).0
    };
    let at = |cell: CellIndex| {
        let (x, y) = cell_centre(&m, cell);
        px(x, y)
    };
    assert_eq!(at(OCC_HALF), geotiff::OCCUPIED);
    assert_eq!(at(WALL), [0, 40, 120]);
    assert_eq!(at(FREE_FULL), [255, 255, 255]);
    assert_eq!(at(FREE_WEAK), [255, 255, 255]);
    // Unknown shows the checkerboard: metre square (8, 5) is odd, the lighter shade.
    assert_eq!(at(UNKNOWN), [237, 237, 238]);
    assert_eq!(
        px(-2.5, 0.5),
        [237, 237, 238],
        "outside the map, square (-3, 0) is odd"
    );
    assert_eq!(px(-1.5, 0.5), [226, 226, 227], "square (-2, 0) is even");
    // 0.5 m grid lines over free space.
    assert_eq!(px(4.004, 4.3), [190, 190, 191]);
    // The path and the victims.
    assert_eq!(px(6.5, 3.5), [120, 0, 240]);
    let v = &m.victims[1];
    assert_eq!(px(v.x + 0.13, v.y), [240, 10, 10], "red disc of 0.175 m");
    assert_ne!(px(v.x + 0.2, v.y), [240, 10, 10], "disc radius");
    let hz = &m.features[0];
    assert_eq!(
        px(hz.x, hz.y + 0.15),
        [255, 140, 0],
        "orange hazard diamond"
    );
    let csv = std::fs::read_to_string(&files.victims_csv).unwrap();
    assert!(
        csv.starts_with("\"victims\"\n\"1.0\"\n\"Rescue Station\"\n"),
        "{csv}"
    );
    assert!(csv.contains("\nid,time,name,x,y,z\n1,"), "{csv}");
    assert_eq!(csv.lines().filter(|l| l.starts_with("2,")).count(), 1);
}

fn poppler(tool: &str) -> Command {
    let found = Command::new(tool).arg("-v").output().is_ok();
    assert!(
        found,
        "`{tool}` is missing: install poppler-utils (apt-get install -y poppler-utils); .ci/run installs it"
    );
    Command::new(tool)
}

fn pdf_text(path: &Path) -> String {
    let out = poppler("pdftotext").arg(path).arg("-").output().unwrap();
    assert!(
        out.status.success(),
        "pdftotext: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn pdf_pages(path: &Path) -> usize {
    let out = poppler("pdfinfo").arg(path).output().unwrap();
    assert!(
        out.status.success(),
        "pdfinfo: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let info = String::from_utf8(out.stdout).unwrap();
    info.lines()
        .find_map(|l| l.strip_prefix("Pages:"))
        .and_then(|n| n.trim().parse().ok())
        .expect("pdfinfo names the page count")
}

fn squeeze(s: &str) -> String {
    s.chars().filter(|c| !c.is_whitespace()).collect()
}

fn write_pdf(m: &ExportModel, paper: Paper, dir: &Path, name: &str) -> PathBuf {
    let path = dir.join(name);
    let mut last = 0.0f32;
    pdf::write_pdf(
        m,
        &pdf::PdfOptions {
            paper,
            ..Default::default()
        },
        &path,
        &mut |f| {
            assert!(f >= last - 1e-6, "progress never goes back");
            last = f;
        },
    )
    .unwrap();
    assert!((last - 1.0).abs() < 1e-6);
    path
}

#[test]
fn pdf_text_is_extractable_and_tables_flow_across_pages() {
    let dir = tempfile::tempdir().unwrap();
    let small = model(2);
    let p2 = write_pdf(&small, Paper::A4, dir.path(), "two.pdf");
    keep(&[&p2]);
    let text = pdf_text(&p2);
    let flat = squeeze(&text);
    assert!(text.contains("Warehouse collapse, run 2"), "{text}");
    assert!(text.contains("Scale 1:"), "{text}");
    assert!(
        text.contains("Ana Duarte") && text.contains("Scout"),
        "{text}"
    );
    for v in &small.victims {
        assert!(
            flat.contains(&squeeze(&v.note)),
            "note of victim {} missing",
            v.number
        );
    }
    assert!(flat.contains("gassmell,noopenflame"));
    assert!(text.contains("Hazard") && flat.contains("collapsedceiling"));
    let many = model(60);
    let p60 = write_pdf(&many, Paper::A4, dir.path(), "sixty.pdf");
    keep(&[&p60]);
    let text60 = squeeze(&pdf_text(&p60));
    for v in &many.victims {
        assert!(
            text60.contains(&squeeze(&v.note)),
            "note of victim {} missing",
            v.number
        );
        assert!(text60.contains(&format!("V{}NOTE", v.number)));
    }
    // A note longer than a page is continued on the next page, nothing lost.
    let mut huge = model(1);
    let words: Vec<String> = (0..1500).map(|k| format!("w{k}")).collect();
    huge.victims[0].note = format!("HUGESTART {} HUGEEND", words.join(" "));
    let ph = write_pdf(&huge, Paper::A4, dir.path(), "huge.pdf");
    keep(&[&ph]);
    let th = pdf_text(&ph);
    assert!(th.contains("(cont.)"), "continued row is marked");
    assert!(pdf_pages(&ph) >= 3);
    let tokens: Vec<&str> = th.split_whitespace().collect();
    let pos = |w: &str| tokens.iter().position(|t| *t == w);
    let mut last = pos("HUGESTART").expect("start of the note");
    for w in words.iter().map(String::as_str).chain(["HUGEEND"]) {
        let p = pos(w).unwrap_or_else(|| panic!("{w} missing"));
        assert!(p > last, "{w} out of order");
        last = p;
    }
    let (n2, n60) = (pdf_pages(&p2), pdf_pages(&p60));
    assert_eq!(n2, 2, "map page + one table page");
    assert!(n60 >= n2 + 3, "60 long victims need more pages: {n60}");
    assert!(text60.contains(&format!("Page{n60}of{n60}")));
    // Every page renders.
    for (path, pages) in [(&p2, n2), (&p60, n60)] {
        let out_prefix = dir.path().join(path.file_stem().unwrap());
        let out = poppler("pdftoppm")
            .args(["-png", "-r", "30"])
            .arg(path)
            .arg(&out_prefix)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "pdftoppm: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let rendered = std::fs::read_dir(dir.path())
            .unwrap()
            .filter(|e| {
                let name = e
                    .as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .into_owned();
                name.starts_with(&*out_prefix.file_name().unwrap().to_string_lossy())
                    && name.ends_with(".png")
            })
            .count();
        assert_eq!(rendered, pages);
    }
    // Letter paper: table pages are 612 × 792 points.
    let pl = write_pdf(&small, Paper::Letter, dir.path(), "letter.pdf");
    let out = poppler("pdfinfo")
        .args(["-f", "2", "-l", "2"])
        .arg(&pl)
        .output()
        .unwrap();
    let info = String::from_utf8_lossy(&out.stdout);
    assert!(info.contains("612 x 792"), "{info}");
    keep(&[&pl]);
}

#[test]
fn nav2_map_reads_back_with_the_same_cell_classes() {
    let m = model(0);
    let dir = tempfile::tempdir().unwrap();
    let yaml = dir.path().join("room.yaml");
    nav2::write_map_yaml(&m.grid, &yaml).unwrap();
    let text = std::fs::read_to_string(&yaml).unwrap();
    assert!(
        text.contains("mode: trinary") && text.contains("free_thresh: 0.196"),
        "{text}"
    );
    let back = nav2::read_map_yaml(&yaml).unwrap().to_grid(250).unwrap();
    let (lo, hi) = m.grid.known_bounds().unwrap();
    for j in lo.j..=hi.j {
        for i in lo.i..=hi.i {
            let c = CellIndex::new(i, j);
            assert_eq!(m.grid.get(c).signum(), back.get(c).signum(), "{c:?}");
        }
    }
}

#[test]
fn a_nav2_floor_plan_shows_under_the_live_map() {
    let dir = tempfile::tempdir().unwrap();
    // The plan: a wall far right of the room, where the live map knows nothing.
    let mut plan = BeliefGrid::new(0.25).unwrap();
    for j in 0..32 {
        plan.set(CellIndex::new(60, j), 100);
    }
    plan.set(FREE_FULL, 100); // the live map says free here, and wins
    let yaml = dir.path().join("plan.yaml");
    nav2::write_map_yaml(&plan, &yaml).unwrap();
    let mut s = sample_session(0);
    s.base_layers
        .push(rescue_station::export::briefing::prior_layer_from_nav2(&yaml, 250).unwrap());
    let m = ExportModel::from_session(&s, &LayerChoice::Newest, t(0)).unwrap();
    assert_eq!(m.grid.get(CellIndex::new(60, 7)), 250, "prior wall");
    assert_eq!(m.grid.get(FREE_FULL), -250, "live map over the prior");
    assert_eq!(m.layer_names[0], "plan (prior)");
    let (img, page) = png::render_png(
        &m,
        &png::PngOptions {
            pixels_per_cell: Some(2),
        },
        &mut |_| {},
    )
    .unwrap();
    let (x, y) = page.map.to_canvas(60.0 * 0.25 + 0.125, 7.0 * 0.25 + 0.125);
    assert_eq!(img.get_pixel(x as u32, y as u32).0, [255, 0, 0]);
}

fn station() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rescue-station"))
}

#[test]
fn export_command_writes_every_output_of_a_session() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("mission.json");
    sample_session(3).save(&session).unwrap();
    let tifdir = dir.path().join("league");
    std::fs::create_dir(&tifdir).unwrap();
    let out = station()
        .arg("export")
        .arg(&session)
        .arg("--pdf")
        .arg(dir.path().join("brief.pdf"))
        .arg("--png")
        .arg(dir.path().join("brief.png"))
        .arg("--geotiff")
        .arg(&tifdir)
        .arg("--map-yaml")
        .arg(dir.path().join("nav.yaml"))
        .arg("--victims-csv")
        .arg(dir.path().join("victims.csv"))
        .args(["--paper", "letter", "--north-deg", "90"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "brief.pdf",
        "brief.png",
        "nav.yaml",
        "nav.pgm",
        "victims.csv",
    ] {
        assert!(dir.path().join(f).is_file(), "{f} missing");
    }
    let base = "RoboCup-2026_Rescue-Station_Warehouse-collapse-run-2";
    for ext in [".tif", ".tfw", "_victims.csv"] {
        assert!(
            tifdir.join(format!("{base}{ext}")).is_file(),
            "{ext} missing"
        );
    }
    let text = pdf_text(&dir.path().join("brief.pdf"));
    assert!(text.contains("North (compass)"), "{text}");
    let csv = std::fs::read_to_string(dir.path().join("victims.csv")).unwrap();
    assert_eq!(
        csv.lines()
            .filter(|l| l.chars().next().is_some_and(|c| c.is_ascii_digit()))
            .count(),
        3
    );
    // Nothing asked, a missing session, a bad layer: clear errors.
    let out = station().arg("export").arg(&session).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("nothing to export"));
    let out = station()
        .arg("export")
        .arg(dir.path().join("nope.json"))
        .arg("--pdf")
        .arg("x.pdf")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope.json"));
    let out = station()
        .arg("export")
        .arg(&session)
        .args(["--png", "x.png", "--layer", "sim1"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("ROBOT_ID:INDEX"));
}

#[test]
fn map_command_has_the_same_exports() {
    // A tiny Carmen log: the robot drives 2 m along x in a corridor 3 m wide.
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("corridor.clf");
    let mut text = String::new();
    for k in 0..20 {
        let x = f64::from(k) * 0.1;
        let ranges: Vec<String> = (0..181)
            .map(|b| {
                let a = (f64::from(b) - 90.0).to_radians();
                format!("{:.3}", (1.5 / a.cos().abs().max(1e-3)).min(2.8))
            })
            .collect();
        text.push_str(&format!(
            "FLASER 181 {} {x:.3} 0.000 0.000 {x:.3} 0.000 0.000 {}.0 host {}.0\n",
            ranges.join(" "),
            100 + k,
            100 + k
        ));
    }
    std::fs::write(&log, text).unwrap();
    let out = station()
        .arg("map")
        .arg(&log)
        .arg("--pdf")
        .arg(dir.path().join("m.pdf"))
        .arg("--geotiff")
        .arg(dir.path().join("m.tif"))
        .arg("--victims-csv")
        .arg(dir.path().join("v.csv"))
        .arg("--png")
        .arg(dir.path().join("m.png"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(pdf_text(&dir.path().join("m.pdf")).contains("Map of corridor.clf"));
    for f in ["m.tif", "m.tfw", "m_victims.csv", "v.csv", "m.png"] {
        assert!(dir.path().join(f).is_file(), "{f} missing");
    }
    let csv = std::fs::read_to_string(dir.path().join("v.csv")).unwrap();
    assert!(
        csv.ends_with("id,time,name,x,y,z\n"),
        "no victims in a mapping run: {csv}"
    );
    // `--session-out`: the run's session, with the mission details given, exports again.
    let session = dir.path().join("run.json");
    let out = station()
        .arg("map")
        .arg(&log)
        .arg("--session-out")
        .arg(&session)
        .arg("--routes-csv")
        .arg(dir.path().join("r.csv"))
        .args(["--incident-id", "INC-7", "--operator", "Bo Lind"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(dir.path().join("r.csv")).unwrap(),
        "victim,reachable,length_m\n"
    );
    let loaded = Session::load(&session).unwrap().session;
    assert_eq!(loaded.mission.incident_id, "INC-7");
    assert_eq!(loaded.mission.operator, "Bo Lind");
    assert_eq!(loaded.robots.len(), 1);
    assert_eq!(loaded.robots[0].path.len(), 20);
    assert!(!loaded.coverage.is_empty(), "the run's coverage is kept");
    let pdf = dir.path().join("again.pdf");
    let out = station()
        .arg("export")
        .arg(&session)
        .arg("--pdf")
        .arg(&pdf)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = squeeze(&pdf_text(&pdf));
    assert!(text.contains("IncidentINC-7"), "{text}");
    assert!(text.contains("PreparedbyBoLind"), "{text}");
}

#[test]
fn export_all_reports_progress_and_the_files() {
    let m = model(2);
    let dir = tempfile::tempdir().unwrap();
    let targets = ExportTargets {
        pdf: Some(dir.path().join("a.pdf")),
        png: Some(dir.path().join("a.png")),
        victims_csv: Some(dir.path().join("a.csv")),
        ..ExportTargets::default()
    };
    let mut seen = Vec::new();
    let files = rescue_station::export::export_all(&m, &targets, &mut |f| seen.push(f)).unwrap();
    assert_eq!(files.len(), 3);
    assert!(
        seen.windows(2).all(|w| w[1] >= w[0] - 1e-6),
        "monotonic: {seen:?}"
    );
    assert_eq!(seen.last().copied(), Some(1.0));
    assert!(seen.iter().any(|&f| f > 0.1 && f < 0.9));
}

/// A corridor 12 m × 3 m at 0.25 m, walled, cut in two by a wall at x = 7.5 m: the robot started at
/// (1.125, 1.375); victim 1 is 5 m straight along the corridor from it, victim 2 lies beyond the
/// wall (seen through a gap in the map, but no route reaches it).
fn corridor_session() -> Session {
    let mut g = BeliefGrid::new(0.25).unwrap();
    let v = g.begin_change();
    for j in 0..12 {
        for i in 0..48 {
            let wall = i == 0 || j == 0 || i == 47 || j == 11 || i == 30;
            g.set_in_batch(CellIndex::new(i, j), if wall { 250 } else { -250 }, v);
        }
    }
    let mut path = Trajectory::new();
    for k in 0..10 {
        path.push(
            f64::from(k),
            Pose2::new(1.125 + 0.2 * f64::from(k), 1.375, 0.0),
        );
    }
    let mut s = Session {
        mission: Mission {
            name: "Corridor drill".into(),
            incident_id: "INC-2026-0415".into(),
            operator: "Ana Duarte".into(),
            started: Some(t(0)),
            ..Mission::default()
        },
        ..Session::default()
    };
    s.robots.push(RobotRecord {
        id: "sim1".into(),
        name: "Scout".into(),
        simulated: true,
        layers: vec![MapLayer {
            name: "onboard".into(),
            source: LayerSource::Onboard { epoch: 1 },
            max_belief: 250,
            grid: EncodedGrid::encode(&g),
        }],
        path,
        start: Some(Pose2::new(1.125, 1.375, 0.0)),
        position_sigmas_m: Vec::new(),
    });
    for (k, (x, y)) in [(6.125, 1.375), (10.125, 1.375)].into_iter().enumerate() {
        let id = s
            .annotations
            .apply(
                Edit::AddVictim {
                    x,
                    y,
                    robot_id: Some("sim1".into()),
                },
                t(60 + k as i64),
            )
            .unwrap();
        if k == 0 {
            s.annotations
                .apply(
                    Edit::SetVictimStatus {
                        id,
                        status: Some(VictimStatus::AliveResponsive),
                    },
                    t(70),
                )
                .unwrap();
        }
    }
    s
}

fn is_route_yellow(p: [u8; 3]) -> bool {
    let [r, g, b] = ROUTE_COLOR;
    p[0].abs_diff(r) < 40 && p[1].abs_diff(g) < 40 && p[2].abs_diff(b) < 60
}

#[test]
fn routes_are_planned_drawn_listed_and_written_as_csv() {
    let m = ExportModel::from_session(&corridor_session(), &LayerChoice::Newest, t(3600)).unwrap();
    // Known answer: 20 straight cells from the start to victim 1; victim 2 is walled off.
    let r1 = m.route_of(1).unwrap().outcome.as_ref().unwrap();
    assert!((r1.length_m - 5.0).abs() < 1e-9, "{}", r1.length_m);
    assert!(m.route_of(2).unwrap().outcome.is_err());
    let dir = tempfile::tempdir().unwrap();
    // PNG: the dashed yellow route lies along the corridor's centre line, not elsewhere.
    let path = dir.path().join("routes.png");
    let page = png::write_png(
        &m,
        &png::PngOptions {
            pixels_per_cell: Some(8),
        },
        &path,
        &mut |_| {},
    )
    .unwrap();
    let img = image::open(&path).unwrap().to_rgb8();
    let yellow_along = |y: f64| {
        (0..400)
            .map(|k| 1.6 + 3.8 * f64::from(k) / 400.0)
            .filter(|&x| {
                let (cx, cy) = page.map.to_canvas(x, y);
                is_route_yellow(img.get_pixel(cx as u32, cy as u32).0)
            })
            .count()
    };
    let on = yellow_along(1.375);
    assert!(on > 150, "dashes cover over a third of the route: {on}");
    assert_eq!(yellow_along(2.375), 0, "no route 1 m off the centre line");
    // Beyond the partition (towards victim 2) nothing is drawn.
    let (cx, cy) = page.map.to_canvas(8.5, 1.375);
    assert!(!is_route_yellow(img.get_pixel(cx as u32, cy as u32).0));
    // PDF: the STANDL fields and the route list.
    let pdf_path = write_pdf(&m, Paper::A4, dir.path(), "routes.pdf");
    keep(&[&path, &pdf_path]);
    let text = squeeze(&pdf_text(&pdf_path));
    for want in [
        "Incident INC-2026-0415",
        "Prepared by Ana Duarte",
        "Prepared 2026-05-28 21:26 UTC",
        "Data shown: robot clock 0.0 s to 9.0 s",
        "Scale 1:",
        "Routes to the victims (2)",
        "Victim 1: 5.0 m from the entry",
        "Victim 2: no route through searched space",
        "at least 0.3 m from anything occupied",
        "never through unknown space.",
        "[alive, responsive]",
        "[status not set]",
    ] {
        assert!(
            text.contains(&squeeze(want)),
            "{want:?} missing from:\n{text}"
        );
    }
    // CSV.
    let csv = rescue_station::export::csv::routes_csv(&m).unwrap();
    assert_eq!(csv, "victim,reachable,length_m\n1,true,5.00\n2,false,\n");
}

#[test]
fn export_prints_the_review_writes_routes_csv_and_strict_refuses() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("corridor.json");
    corridor_session().save(&session).unwrap();
    let csv = dir.path().join("routes.csv");
    let pdf = dir.path().join("brief.pdf");
    let out = station()
        .arg("export")
        .arg(&session)
        .arg("--routes-csv")
        .arg(&csv)
        .arg("--pdf")
        .arg(&pdf)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert_eq!(
        std::fs::read_to_string(&csv).unwrap(),
        "victim,reachable,length_m\n1,true,5.00\n2,false,\n"
    );
    for want in [
        "Victim 2 has no status",
        "Victim 2: no route through searched space",
        "found 2 items to look at",
    ] {
        assert!(stderr.contains(want), "{want:?} missing from:\n{stderr}");
    }
    assert!(!stderr.contains("Victim 1 has no status"), "{stderr}");
    assert!(pdf_text(&pdf).contains("INC-2026-0415"));
    // A wider clearance closes the corridor (1.5 m from both walls): nothing reachable.
    let out = station()
        .arg("export")
        .arg(&session)
        .arg("--routes-csv")
        .arg(&csv)
        .args(["--route-clearance", "1.5"])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert_eq!(
        std::fs::read_to_string(&csv).unwrap(),
        "victim,reachable,length_m\n1,false,\n2,false,\n"
    );
    // --strict: the same review fails the export and writes nothing.
    let strict_csv = dir.path().join("strict.csv");
    let out = station()
        .arg("export")
        .arg(&session)
        .arg("--routes-csv")
        .arg(&strict_csv)
        .arg("--strict")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("--strict"), "{stderr}");
    assert!(!strict_csv.exists());
    // Absurd clearance: a clear error naming the flag.
    let out = station()
        .arg("export")
        .arg(&session)
        .arg("--routes-csv")
        .arg(&csv)
        .args(["--route-clearance", "-1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--route-clearance"));
}

/// A `graph` run's account of its own error reaches the handover: the PDF says how sure the
/// positions are and gives a ± under each victim's distance, the map dots the stretch that may be
/// off by more than a metre; a path with no such account is drawn and worded as before.
#[test]
fn the_briefing_says_how_sure_the_positions_are() {
    let mut s = sample_session(2);
    let n = s.robots[0].path.len();
    // σ grows along the path: 3σ passes 1 m two thirds of the way along.
    s.robots[0].position_sigmas_m = (0..n).map(|k| 0.5 * k as f64 / n as f64).collect();
    let sure = ExportModel::from_session(&s, &LayerChoice::Newest, t(3600)).unwrap();
    let plain = model(2);
    let dir = tempfile::tempdir().unwrap();
    let text = squeeze(&pdf_text(&write_pdf(
        &sure,
        Paper::A4,
        dir.path(),
        "sure.pdf",
    )));
    assert!(
        text.contains(&squeeze("How sure the positions are")),
        "{text}"
    );
    assert!(
        text.contains(&squeeze("(worst) of where they are shown")),
        "{text}"
    );
    assert!(text.contains(&squeeze("it is dotted on the map")), "{text}");
    for v in &sure.victims {
        let u = sure.position_uncertainty_at(v.x, v.y).unwrap();
        assert!(
            text.contains(&format!("±{u:.2}")),
            "victim {}: ±{u:.2} in {text}",
            v.number
        );
    }
    assert!(
        !text.contains(&squeeze("These figures cover the first")),
        "{text}"
    );
    // A live run saved between two redraws: the account covers the first poses only, and the
    // briefing says so.
    let mut live = s.clone();
    live.robots[0].position_sigmas_m.truncate(n / 2);
    let live = ExportModel::from_session(&live, &LayerChoice::Newest, t(3600)).unwrap();
    let live_text = squeeze(&pdf_text(&write_pdf(
        &live,
        Paper::A4,
        dir.path(),
        "live.pdf",
    )));
    let share = (100.0 * (n / 2) as f64 / n as f64).floor();
    assert!(
        live_text.contains(&squeeze(&format!(
            "These figures cover the first {share} % of the path"
        ))),
        "{live_text}"
    );
    let plain_text = squeeze(&pdf_text(&write_pdf(
        &plain,
        Paper::A4,
        dir.path(),
        "plain.pdf",
    )));
    assert!(!plain_text.contains(&squeeze("How sure")) && !plain_text.contains('±'));
    // On the map: the first stretch is solid, the last one dotted.
    let opts = png::PngOptions {
        pixels_per_cell: Some(4),
    };
    let blue_share = |m: &ExportModel, a: (f64, f64), b: (f64, f64)| {
        let (img, page) = png::render_png(m, &opts, &mut |_| {}).unwrap();
        let blue = (0..100)
            .filter(|&k| {
                let f = f64::from(k) / 100.0;
                let (cx, cy) = page
                    .map
                    .to_canvas(a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f);
                img.get_pixel(cx.floor() as u32, cy.floor() as u32).0
                    == rescue_station::mapping::render::PATH_BLUE
            })
            .count();
        blue as f64 / 100.0
    };
    let first = ((2.0, 1.25), (4.6, 1.9));
    let last = ((8.4, 5.24), (10.2, 6.32));
    let (sure_first, sure_last) = (
        blue_share(&sure, first.0, first.1),
        blue_share(&sure, last.0, last.1),
    );
    let (plain_first, plain_last) = (
        blue_share(&plain, first.0, first.1),
        blue_share(&plain, last.0, last.1),
    );
    eprintln!(
        "blue along the path: first {sure_first}, last {sure_last} (no account: {plain_first}, \
         {plain_last})"
    );
    assert_eq!(
        sure_first, plain_first,
        "the sure stretch is drawn as before"
    );
    assert!(plain_last > 0.9, "{plain_last}");
    assert!(sure_last < 0.7 * plain_last, "dotted: {sure_last}");
}
