//! The camera panel (`camera_ui`): the selected robot's newest camera frame, fitted to the panel,
//! with its age, so the operator can identify victims without another tool.

use std::time::Instant;

use egui::{Color32, RichText, TextureHandle, TextureOptions, Ui};

use crate::mapping::camera::CameraFrame;

/// A frame older than this is flagged: the operator must not take an old picture for the present.
pub const STALE_AFTER_S: f64 = 2.0;
/// Heading of the panel.
pub const CAMERA_HEADING: &str = "Camera";

/// The uploaded texture and what it shows.
#[derive(Default)]
pub struct CameraUi {
    shown: Option<(String, u64, TextureHandle)>,
}

impl CameraUi {
    /// Robot id and frame number of the picture on screen.
    pub fn shown(&self) -> Option<(&str, u64)> {
        self.shown.as_ref().map(|(r, s, _)| (r.as_str(), *s))
    }
}

/// Draws the frame; uploads it only when it is a new one.
pub fn camera_ui(ui: &mut Ui, cam: &mut CameraUi, robot_id: &str, frame: &CameraFrame) {
    ui.heading(CAMERA_HEADING);
    let fresh = !matches!(&cam.shown, Some((r, s, _)) if r == robot_id && *s == frame.seq);
    if fresh {
        let size = [frame.width as usize, frame.height as usize];
        if frame.rgba.len() == size[0] * size[1] * 4 {
            let image = egui::ColorImage::from_rgba_unmultiplied(size, &frame.rgba);
            match &mut cam.shown {
                Some((r, s, tex)) if r == robot_id => {
                    tex.set(image, TextureOptions::LINEAR);
                    *s = frame.seq;
                }
                _ => {
                    let tex = ui
                        .ctx()
                        .load_texture("camera", image, TextureOptions::LINEAR);
                    cam.shown = Some((robot_id.to_string(), frame.seq, tex));
                }
            }
        }
    }
    let age_s = Instant::now()
        .saturating_duration_since(frame.received)
        .as_secs_f64();
    let age = super::format_duration(age_s);
    if age_s > STALE_AFTER_S {
        ui.label(
            RichText::new(format!("STALE: last frame {age} ago"))
                .strong()
                .color(Color32::from_rgb(255, 170, 60)),
        );
    } else {
        ui.label(RichText::new(format!("{} · {age} ago", frame.topic)).small());
    }
    if let Some((_, _, tex)) = &cam.shown {
        let w = ui.available_width().max(40.0);
        let h = w * frame.height as f32 / frame.width.max(1) as f32;
        ui.add(egui::Image::new((tex.id(), egui::vec2(w, h))))
            .on_hover_text(format!("{}×{} px", frame.width, frame.height));
    }
    // Keep the age ticking while the panel is visible.
    ui.ctx()
        .request_repaint_after(std::time::Duration::from_millis(250));
}
