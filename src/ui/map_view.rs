//! The map view: belief tiles, 1 m grid, path, robot, start, scan rays and markers, with pan,
//! zoom-around-cursor, follow and the tools. All state changes go through [`AppState`].

use chrono::{DateTime, Utc};
use egui::{
    Align2, Color32, CursorIcon, FontId, Painter, PointerButton, Pos2, Rect, Response, Sense,
    Shape, Stroke, StrokeKind, Ui, Vec2,
};

use crate::export::mappage;
use crate::mapping::geometry::Pose2;
use crate::mapping::render::{self, ColorScheme};
use crate::session::annotations::{FeatureKind, Marker, MarkerId, MarkerKind};
use crate::station::app_state::{AppState, MARKER_HIT_POINTS, Tool};
use crate::station::view::{ScreenRect, ViewTransform, format_length, grid_spacing_m, scale_bar};

use super::tile_cache::TileCaches;

/// Accessible name of the map widget (tests find it by this label).
pub const MAP_LABEL: &str = "Map";

/// Marker radius on screen, points.
pub const MARKER_RADIUS: f32 = 13.0;

/// GUI-side state of the map view: tile textures and an ongoing marker drag.
#[derive(Default)]
pub struct MapViewUi {
    /// Textures of the layers drawn.
    pub caches: TileCaches,
    drag: Option<MarkerDrag>,
    context_point: Option<[f64; 2]>,
    /// What the last frame drew, for the status bar and the benchmark.
    pub last_frame: MapFrameStats,
}

#[derive(Clone, Copy, Debug)]
struct MarkerDrag {
    id: MarkerId,
    point_in_map: [f64; 2],
}

/// Counters of one frame of the map view.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MapFrameStats {
    /// Tiles brought into the textures this frame (all layers).
    pub tiles_uploaded: usize,
    /// Changed tiles still queued (all layers).
    pub tiles_pending: usize,
    /// Texels uploaded to the GPU this frame.
    pub texels_uploaded: usize,
    /// Chunk textures drawn.
    pub chunks_drawn: usize,
    /// Chunks built this frame.
    pub chunks_built: usize,
    /// Visible chunks still waiting to be built.
    pub chunks_waiting: usize,
    /// Pyramid level of the shown robot's layer.
    pub level: u32,
    /// GPU texture bytes held by the map (all cached layers).
    pub texture_bytes: usize,
}

impl MapFrameStats {
    fn add(&mut self, s: &super::tile_cache::TileCacheStats) {
        self.tiles_uploaded += s.tiles_uploaded_last_sync;
        self.tiles_pending += s.tiles_pending;
        self.texels_uploaded += s.texels_uploaded_last_frame;
        self.chunks_drawn += s.chunks_drawn;
        self.chunks_built += s.chunks_built_last_paint;
        self.chunks_waiting += s.chunks_waiting;
        self.level = s.level;
    }
}

fn rgb(c: render::Rgb) -> Color32 {
    Color32::from_rgb(c[0], c[1], c[2])
}

fn pos(p: [f64; 2]) -> Pos2 {
    Pos2::new(p[0] as f32, p[1] as f32)
}

fn screen_rect(r: Rect) -> ScreenRect {
    ScreenRect::new(
        [f64::from(r.min.x), f64::from(r.min.y)],
        [f64::from(r.max.x), f64::from(r.max.y)],
    )
}

/// Shows the map in all the space left in `ui`, handles the pointer, and returns the response.
pub fn map_view_ui(
    ui: &mut Ui,
    state: &mut AppState,
    mv: &mut MapViewUi,
    now: DateTime<Utc>,
) -> Response {
    let (rect, response) = ui.allocate_exact_size(ui.available_size(), Sense::click_and_drag());
    if state.show_coverage {
        state.refresh_searched(std::time::Instant::now());
    }
    response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Canvas, true, MAP_LABEL));
    let viewport = screen_rect(rect);
    state.last_viewport = Some(viewport);
    if state.fit_pending {
        state.fit_to_map(Some(viewport));
    }

    handle_input(ui, &response, state, mv, &viewport, now);
    state.apply_follow();

    let painter = ui.painter_at(rect);
    paint_map(ui.ctx(), &painter, state, mv, &viewport);
    mv.caches.end_frame();
    response
}

fn handle_input(
    ui: &Ui,
    response: &Response,
    state: &mut AppState,
    mv: &mut MapViewUi,
    viewport: &ScreenRect,
    now: DateTime<Utc>,
) {
    let to_map = |state: &AppState, p: Pos2| {
        state
            .view
            .map_from_screen(viewport, [f64::from(p.x), f64::from(p.y)])
    };
    state.cursor_in_map = response.hover_pos().map(|p| to_map(state, p));

    // Zoom: wheel, ctrl+wheel or pinch, around the cursor (around the centre while following, so
    // the robot stays put).
    if response.hovered() || response.contains_pointer() {
        let (scroll, zoom) = ui.input(|i| (i.smooth_scroll_delta(), i.zoom_delta()));
        let factor = f64::from(zoom) * (f64::from(scroll.y) * 0.002).exp();
        if (factor - 1.0).abs() > 1e-6 {
            let anchor = match (state.follow, response.hover_pos()) {
                (false, Some(p)) => [f64::from(p.x), f64::from(p.y)],
                _ => viewport.center(),
            };
            state.view.zoom_around(viewport, anchor, factor);
        }
    }

    // Dragging a marker (select tool, press on a marker) or panning.
    let hit_radius_m = MARKER_HIT_POINTS / state.view.points_per_metre;
    if response.drag_started_by(PointerButton::Primary)
        && state.tool == Tool::Select
        && let Some(origin) = ui.input(|i| i.pointer.press_origin())
        && let Some(id) = state.marker_at(to_map(state, origin), hit_radius_m)
    {
        state.select(Some(id));
        mv.drag = Some(MarkerDrag {
            id,
            point_in_map: to_map(state, origin),
        });
    }
    if let Some(drag) = &mut mv.drag {
        if let Some(p) = response.interact_pointer_pos() {
            drag.point_in_map = to_map(state, p);
        }
        ui.ctx().set_cursor_icon(CursorIcon::Grabbing);
        if response.drag_stopped() || !response.dragged() {
            let d = *drag;
            mv.drag = None;
            if let Err(e) = state.move_marker(d.id, d.point_in_map, now) {
                state.notify(
                    crate::station::app_state::NoticeLevel::Error,
                    format!("cannot move the marker: {e}"),
                );
            }
        }
    } else if response.dragged() {
        let d = response.drag_delta();
        if d != Vec2::ZERO {
            state.view.pan_by_screen([f64::from(d.x), f64::from(d.y)]);
            state.follow = false;
        }
    }

    if response.clicked()
        && let Some(p) = response.interact_pointer_pos()
    {
        let outcome = state.click_map(to_map(state, p), hit_radius_m, now);
        if let crate::station::app_state::ClickOutcome::Refused(e) = outcome {
            state.notify(
                crate::station::app_state::NoticeLevel::Error,
                format!("cannot place the marker: {e}"),
            );
        }
    }

    // Right click: drop a marker here whatever the tool. The point is remembered when the menu
    // opens (later clicks land on the menu, not the map).
    if response.secondary_clicked() {
        mv.context_point = response.interact_pointer_pos().map(|p| to_map(state, p));
    }
    response.context_menu(|ui| {
        let Some(point) = mv.context_point else {
            return;
        };
        if ui.button("Victim here").clicked() {
            let _ = state.drop_victim_at(point, now);
            ui.close();
        }
        if ui
            .button(format!("{} here", state.feature_kind.label()))
            .clicked()
        {
            let _ = state.drop_feature_at(point, now);
            ui.close();
        }
        if ui.button("Centre here").clicked() {
            state.follow = false;
            state.view.center_on(point);
            ui.close();
        }
    });

    if state.tool != Tool::Select && response.hovered() {
        ui.ctx().set_cursor_icon(CursorIcon::Crosshair);
    }
}

fn paint_map(
    ctx: &egui::Context,
    painter: &Painter,
    state: &AppState,
    mv: &mut MapViewUi,
    viewport: &ScreenRect,
) {
    let rect = painter.clip_rect();
    let unknown = rgb(state.scheme.color(0, 250));
    painter.rect_filled(rect, 0.0, unknown);
    let view = state.view;

    let mut stats = MapFrameStats::default();
    for (k, layer) in state.base_layers.iter().enumerate() {
        let cache = mv.caches.get("", &format!("base-{k}-{}", layer.name));
        cache.sync(ctx, layer, state.scheme);
        cache.paint(painter, layer, &view, viewport);
        stats.add(&cache.stats());
    }
    let robot = state.robot();
    if let Some(r) = robot
        && let Some(layer) = r.shown()
    {
        let cache = mv.caches.get(&r.id, &layer.name);
        cache.sync(ctx, layer, state.scheme);
        cache.paint(painter, layer, &view, viewport);
        stats.add(&cache.stats());
    }
    stats.texture_bytes = mv.caches.texture_bytes();
    mv.last_frame = stats;

    // Overlays drawn over the map and under the robot, path and markers go here (in map
    // coordinates through `view.screen_from_map`), after the belief layers above.

    if state.show_grid {
        paint_grid(painter, &view, viewport, state.scheme);
    }
    if let Some(r) = robot {
        if state.show_rays
            && let Some(scan) = &r.latest_scan
        {
            paint_rays(painter, &view, viewport, scan, state.scheme);
        }
        paint_path(painter, &view, viewport, r.path.poses(), &r.unsure_poses());
        if let Some(s) = r.start_pose() {
            let c = pos(view.screen_from_map(viewport, [s.x, s.y]));
            painter.circle_filled(c, 8.0, Color32::WHITE);
            painter.circle_filled(c, 5.0, rgb(render::PATH_BLUE));
        }
        if let Some(p) = r.pose() {
            paint_robot(painter, &view, viewport, p);
        }
    } else {
        painter.text(
            rect.center(),
            Align2::CENTER_CENTER,
            "No map yet: connect a robot (--connect) or open a log or session (File > Open)",
            FontId::proportional(18.0),
            Color32::from_gray(200),
        );
    }

    super::overlays::paint_overlays(painter, state, &view, viewport);
    for m in state.visible_markers() {
        let at = match mv.drag {
            Some(d) if d.id == m.id => d.point_in_map,
            _ => [m.x, m.y],
        };
        let selected = state.selection == Some(m.id);
        paint_marker(
            painter,
            pos(view.screen_from_map(viewport, at)),
            m,
            selected,
        );
    }

    paint_scale_bar(painter, &view, rect, state.scheme);
    if let Some(c) = state.cursor_in_map {
        let d = state.from_start(c);
        painter.text(
            rect.right_bottom() + Vec2::new(-10.0, -10.0),
            Align2::RIGHT_BOTTOM,
            format!("x {:+.2} m   y {:+.2} m   from start", d[0], d[1]),
            FontId::monospace(15.0),
            overlay_text(state.scheme),
        );
    }
}

fn overlay_text(scheme: ColorScheme) -> Color32 {
    match scheme {
        ColorScheme::Seed => Color32::from_gray(235),
        ColorScheme::Robocup => Color32::from_gray(20),
    }
}

fn paint_grid(painter: &Painter, view: &ViewTransform, viewport: &ScreenRect, scheme: ColorScheme) {
    let spacing = grid_spacing_m(view.points_per_metre, 6.0);
    let color = match scheme {
        ColorScheme::Seed => rgb(render::GRID_LINE),
        ColorScheme::Robocup => Color32::from_rgb(200, 200, 205),
    };
    let stroke = Stroke::new(1.0, color);
    let vis = view.visible_map_box(viewport);
    let mut x = (vis.min[0] / spacing).ceil() * spacing;
    while x <= vis.max[0] {
        let sx = view.screen_from_map(viewport, [x, 0.0])[0] as f32;
        painter.line_segment(
            [
                Pos2::new(sx, viewport.min[1] as f32),
                Pos2::new(sx, viewport.max[1] as f32),
            ],
            stroke,
        );
        x += spacing;
    }
    let mut y = (vis.min[1] / spacing).ceil() * spacing;
    while y <= vis.max[1] {
        let sy = view.screen_from_map(viewport, [0.0, y])[1] as f32;
        painter.line_segment(
            [
                Pos2::new(viewport.min[0] as f32, sy),
                Pos2::new(viewport.max[0] as f32, sy),
            ],
            stroke,
        );
        y += spacing;
    }
}

/// The path as a polyline, skipping points closer than a point to the last one drawn (a long run
/// has many more poses than the screen has pixels along it); dotted where `unsure` (the pose
/// graph's 3σ beyond a metre, as on the exported map).
fn paint_path(
    painter: &Painter,
    view: &ViewTransform,
    viewport: &ScreenRect,
    poses: &[crate::mapping::trajectory::TimedPose],
    unsure: &[bool],
) {
    let stroke = Stroke::new(2.5, rgb(render::PATH_BLUE));
    let flush = |pts: &mut Vec<Pos2>, dotted: bool| {
        if pts.len() >= 2 {
            if dotted {
                painter.extend(Shape::dashed_line(pts, stroke, 2.0, 4.0));
            } else {
                painter.add(Shape::line(pts.clone(), stroke));
            }
        }
        // The next run starts where this one ended: no gap.
        let joint = pts.last().copied();
        pts.clear();
        pts.extend(joint);
    };
    let mut pts: Vec<Pos2> = Vec::new();
    let mut dotted = false;
    for (k, p) in poses.iter().enumerate() {
        let s = pos(view.screen_from_map(viewport, [p.pose.x, p.pose.y]));
        let flag = unsure.get(k).copied().unwrap_or(false);
        if flag != dotted {
            flush(&mut pts, dotted);
            dotted = flag;
        }
        if pts.last().is_none_or(|l| l.distance_sq(s) >= 1.0) {
            pts.push(s);
        }
    }
    flush(&mut pts, dotted);
}

fn paint_robot(painter: &Painter, view: &ViewTransform, viewport: &ScreenRect, pose: Pose2) {
    let c = pos(view.screen_from_map(viewport, [pose.x, pose.y]));
    // Screen y is down: a heading θ (CCW in the map) points to (cos θ, −sin θ) on screen.
    let (s, co) = (pose.theta as f32).sin_cos();
    let fwd = Vec2::new(co, -s);
    let side = Vec2::new(-fwd.y, fwd.x);
    let tip = c + fwd * 16.0;
    let left = c - fwd * 9.0 + side * 10.0;
    let right = c - fwd * 9.0 - side * 10.0;
    let back = c - fwd * 4.0;
    painter.add(Shape::convex_polygon(
        vec![tip, left, back],
        Color32::WHITE,
        Stroke::new(2.0, rgb(render::PATH_BLUE)),
    ));
    painter.add(Shape::convex_polygon(
        vec![tip, back, right],
        Color32::WHITE,
        Stroke::new(2.0, rgb(render::PATH_BLUE)),
    ));
}

fn paint_rays(
    painter: &Painter,
    view: &ViewTransform,
    viewport: &ScreenRect,
    scan: &crate::mapping::scan::LaserScan,
    scheme: ColorScheme,
) {
    let origin = scan.sensor_pose_in_map;
    let o = pos(view.screen_from_map(viewport, [origin.x, origin.y]));
    let step = (scan.ranges.len() / 360).max(1);
    // Yellow on the dark seed map, deep orange on the light RoboCup one.
    let (r, g, b) = match scheme {
        ColorScheme::Seed => (255, 230, 60),
        ColorScheme::Robocup => (230, 90, 0),
    };
    let stroke = Stroke::new(1.0, Color32::from_rgba_unmultiplied(r, g, b, 120));
    let dot = Color32::from_rgb(r, g, b);
    for (k, &r) in scan.ranges.iter().enumerate().step_by(step) {
        let r = f64::from(r);
        if !(r.is_finite() && r > 0.0 && r < 100.0) {
            continue;
        }
        let a = origin.theta + scan.beam_angle(k);
        let end = [origin.x + r * a.cos(), origin.y + r * a.sin()];
        let e = pos(view.screen_from_map(viewport, end));
        painter.line_segment([o, e], stroke);
        painter.circle_filled(e, 1.5, dot);
    }
}

/// Marker look, the same as the exports' map page ([`crate::export::mappage`]): victims are a
/// white disc in a magenta ring with the number in black (magenta never occurs in the seed
/// shading, so a victim cannot be mistaken for a wall) and the status badge of
/// [`crate::export::symbols::status_badge`] at the upper right, with `×N` for several persons;
/// features the outline and fill of their kind ([`crate::export::symbols::feature_symbol`]),
/// outlined in black, with their label beside them.
pub fn paint_marker(painter: &Painter, c: Pos2, m: &Marker, selected: bool) {
    let r = MARKER_RADIUS;
    if selected {
        painter.circle_stroke(c, r + 5.0, Stroke::new(3.0, Color32::from_rgb(255, 240, 0)));
    }
    match &m.kind {
        MarkerKind::Victim { number } => {
            painter.circle_filled(c, r, rgb(mappage::VICTIM_RING));
            painter.circle_filled(c, r * 0.76, rgb(mappage::VICTIM_FILL));
            painter.text(
                c,
                Align2::CENTER_CENTER,
                number.to_string(),
                FontId::proportional(match number {
                    0..=9 => 14.0,
                    10..=99 => 12.0,
                    _ => 9.0,
                }),
                Color32::BLACK,
            );
            if let Some((letter, colour)) = crate::export::symbols::status_badge(m.status) {
                let b = c + Vec2::new(0.85 * r, -0.85 * r);
                let br = 0.48 * r;
                painter.circle_filled(b, br * 1.18, Color32::WHITE);
                painter.circle_filled(b, br, rgb(colour));
                painter.text(
                    b,
                    Align2::CENTER_CENTER,
                    letter,
                    FontId::proportional(br * 1.5),
                    Color32::WHITE,
                );
            }
            if let Some(n) = m.persons.filter(|&n| n > 1) {
                let galley = painter.layout_no_wrap(
                    format!("×{n}"),
                    FontId::proportional(12.0),
                    Color32::WHITE,
                );
                let at = c + Vec2::new(0.7 * r, 0.45 * r);
                let bg = Rect::from_min_size(at, galley.size()).expand(2.0);
                painter.rect_filled(bg, 3.0, Color32::from_black_alpha(200));
                painter.galley(at, galley, Color32::WHITE);
            }
        }
        MarkerKind::Feature { feature } => {
            paint_feature_shape(painter, c, r, feature);
            let galley = painter.layout_no_wrap(
                feature.label().to_string(),
                FontId::proportional(14.0),
                Color32::WHITE,
            );
            let mut text_rect = Rect::from_min_size(
                c + Vec2::new(r + 6.0, -galley.size().y / 2.0),
                galley.size(),
            )
            .expand(3.0);
            // Near the right edge the label goes to the left of the marker, so it stays readable.
            if text_rect.max.x > painter.clip_rect().max.x {
                text_rect =
                    text_rect.translate(Vec2::new(-(text_rect.width() + 2.0 * r + 12.0), 0.0));
            }
            painter.rect_filled(text_rect, 3.0, Color32::from_black_alpha(190));
            painter.rect_stroke(
                text_rect,
                3.0,
                Stroke::new(1.0, feature_fill(feature)),
                StrokeKind::Inside,
            );
            painter.galley(text_rect.min + Vec2::splat(3.0), galley, Color32::WHITE);
        }
    }
}

fn feature_fill(feature: &FeatureKind) -> Color32 {
    rgb(crate::export::symbols::feature_symbol(feature).fill)
}

/// A feature's shape: the outline and fill of its kind, as in the exports, outlined in black.
/// (`point_in_symbol` is y down, as the screen is.)
pub fn paint_feature_shape(painter: &Painter, c: Pos2, r: f32, feature: &FeatureKind) {
    let symbol = crate::export::symbols::feature_symbol(feature);
    let points = crate::export::symbols::outline_at(&symbol, (c.x, c.y), r, 0.0)
        .into_iter()
        .map(|(x, y)| Pos2::new(x, y))
        .collect();
    painter.add(Shape::convex_polygon(
        points,
        rgb(symbol.fill),
        Stroke::new(2.0, Color32::BLACK),
    ));
}

fn paint_scale_bar(painter: &Painter, view: &ViewTransform, rect: Rect, scheme: ColorScheme) {
    let (metres, points) = scale_bar(view.points_per_metre, 160.0);
    let color = overlay_text(scheme);
    let left = rect.left_bottom() + Vec2::new(16.0, -18.0);
    let right = left + Vec2::new(points as f32, 0.0);
    let stroke = Stroke::new(3.0, color);
    painter.line_segment([left, right], stroke);
    painter.line_segment([left, left - Vec2::new(0.0, 8.0)], stroke);
    painter.line_segment([right, right - Vec2::new(0.0, 8.0)], stroke);
    painter.text(
        left + Vec2::new(0.0, -12.0),
        Align2::LEFT_BOTTOM,
        format_length(metres),
        FontId::proportional(15.0),
        color,
    );
}
