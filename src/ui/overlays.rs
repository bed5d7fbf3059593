//! Overlays on the map view that are not the map itself: the searched area (View → Searched area:
//! 1 m squares tinted by when a beam last touched them, in the exports' age colours) and the routes
//! to the victims (View → Routes to victims), drawn like the exports draw them (dashed yellow over a
//! black casing, the victim's number and the length halfway along).

use egui::{Align2, Color32, FontId, Painter, Pos2, Shape, Stroke};

use crate::export::symbols::{AGE_COLORS, AGE_LABELS, ROUTE_COLOR, age_class};
use crate::mapping::coverage::SQUARE_M;
use crate::station::app_state::AppState;
use crate::station::view::{ScreenRect, ViewTransform};

/// Draws the overlays the operator turned on.
pub fn paint_overlays(
    painter: &Painter,
    state: &AppState,
    view: &ViewTransform,
    viewport: &ScreenRect,
) {
    if state.show_coverage {
        paint_coverage(painter, state, view, viewport);
    }
    if state.show_routes {
        paint_routes(painter, state, view, viewport);
    }
}

/// The shown robot's searched squares, each tinted by how long ago a beam last touched it, with
/// the searched-area line and the age legend in the corner.
fn paint_coverage(
    painter: &Painter,
    state: &AppState,
    view: &ViewTransform,
    viewport: &ScreenRect,
) {
    let clip = painter.clip_rect();
    if let Some(robot) = state.robot() {
        for (sq, age) in robot.coverage.ages() {
            let [x, y] = sq.min_corner_in_map();
            let a = view.screen_from_map(viewport, [x, y]);
            let b = view.screen_from_map(viewport, [x + SQUARE_M, y + SQUARE_M]);
            let rect = egui::Rect::from_two_pos(
                Pos2::new(a[0] as f32, a[1] as f32),
                Pos2::new(b[0] as f32, b[1] as f32),
            );
            if !clip.intersects(rect) {
                continue;
            }
            let [r, g, b] = AGE_COLORS
                .get(age_class(age))
                .copied()
                .unwrap_or([128, 128, 128]);
            painter.rect_filled(rect, 0.0, Color32::from_rgba_unmultiplied(r, g, b, 70));
        }
    }
    let mut at = clip.left_top() + egui::vec2(10.0, 10.0);
    if let Some((_, text)) = &state.searched_summary {
        painter.text(
            at,
            Align2::LEFT_TOP,
            text,
            FontId::proportional(14.0),
            Color32::WHITE,
        );
        at.y += 20.0;
    }
    for (k, label) in AGE_LABELS.iter().enumerate() {
        let [r, g, b] = AGE_COLORS.get(k).copied().unwrap_or([128, 128, 128]);
        let swatch = egui::Rect::from_min_size(at, egui::vec2(14.0, 14.0));
        painter.rect_filled(swatch, 2.0, Color32::from_rgb(r, g, b));
        painter.text(
            at + egui::vec2(20.0, 0.0),
            Align2::LEFT_TOP,
            format!("last observed {label}"),
            FontId::proportional(13.0),
            Color32::WHITE,
        );
        at.y += 18.0;
    }
}

fn paint_routes(painter: &Painter, state: &AppState, view: &ViewTransform, viewport: &ScreenRect) {
    let [r, g, b] = ROUTE_COLOR;
    let yellow = Color32::from_rgb(r, g, b);
    for route in &state.routes {
        let mut pts: Vec<Pos2> = Vec::with_capacity(route.points_in_map.len());
        for p in &route.points_in_map {
            let s = view.screen_from_map(viewport, *p);
            let s = Pos2::new(s[0] as f32, s[1] as f32);
            if pts.last().is_none_or(|l| l.distance_sq(s) >= 1.0) {
                pts.push(s);
            }
        }
        if pts.len() < 2 {
            continue;
        }
        painter.add(Shape::line(pts.clone(), Stroke::new(5.0, Color32::BLACK)));
        painter.extend(Shape::dashed_line(
            &pts,
            Stroke::new(3.0, yellow),
            10.0,
            6.0,
        ));
        let mid = pts[pts.len() / 2];
        painter.text(
            mid + egui::vec2(6.0, -6.0),
            Align2::LEFT_BOTTOM,
            format!("{}: {:.1} m", route.number, route.length_m),
            FontId::proportional(14.0),
            yellow,
        );
    }
}
