//! Overlays on the map view that are not the map itself: the routes to the victims (View → Routes
//! to victims), drawn like the exports draw them (dashed yellow over a black casing, the victim's
//! number and the length halfway along).

use egui::{Align2, Color32, FontId, Painter, Pos2, Shape, Stroke};

use crate::export::symbols::ROUTE_COLOR;
use crate::station::app_state::AppState;
use crate::station::view::{ScreenRect, ViewTransform};

/// Draws the overlays the operator turned on.
pub fn paint_overlays(
    painter: &Painter,
    state: &AppState,
    view: &ViewTransform,
    viewport: &ScreenRect,
) {
    if state.show_routes {
        paint_routes(painter, state, view, viewport);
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
