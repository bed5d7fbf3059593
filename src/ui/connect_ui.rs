//! The Connect dialog (File > Connect to robot…): a Rescue Station robot, a ROS 2 robot over
//! rmw_zenoh, or a DDS robot behind zenoh-bridge-ros2dds. It edits a
//! [`crate::station::connect::ConnectRequest`]; [`crate::ui::app`] checks it and starts the source.

use egui::{Color32, Id, Modal, RichText, TextEdit};

use crate::station::connect::{ConnectRequest, RobotKind};

/// Label of the dialog's connect button.
pub const CONNECT_LABEL: &str = "Connect";

/// What the operator did in the dialog.
#[derive(Clone, Debug, PartialEq)]
pub enum ConnectAction {
    /// Connect with these fields.
    Connect(ConnectRequest),
    /// Close without connecting.
    Cancel,
}

/// Draws the dialog. `error` is the last refusal (shown under the fields, in the operator's words).
pub fn connect_dialog_ui(
    ctx: &egui::Context,
    request: &mut ConnectRequest,
    error: Option<&str>,
) -> Option<ConnectAction> {
    let mut action = None;
    let modal = Modal::new(Id::unique("connect-dialog")).show(ctx, |ui| {
        ui.set_max_width(560.0);
        ui.heading("Connect to a robot");
        ui.horizontal_wrapped(|ui| {
            for kind in RobotKind::ALL {
                ui.radio_value(&mut request.kind, kind, kind.label());
            }
        });
        egui::Grid::new("connect-grid")
            .num_columns(2)
            .show(ui, |ui| {
                let l = ui.label("Endpoint");
                ui.add(
                    TextEdit::singleline(&mut request.endpoint)
                        .hint_text("tcp/192.168.1.20:7447")
                        .desired_width(330.0),
                )
                .labelled_by(l.id);
                ui.end_row();
                ui.label("");
                ui.checkbox(
                    &mut request.listen,
                    "Listen on it (the robot connects to the station)",
                );
                ui.end_row();
                if !request.kind.is_ros2()
                    && let Some(keys) = &request.keys
                {
                    let text = format!(
                        "Use the mission keys ({} from {})",
                        keys.identity,
                        keys.dir.display()
                    );
                    ui.label("");
                    ui.checkbox(&mut request.use_keys, text).on_hover_text(
                        "Mutual TLS with the mission's certificates and access control",
                    );
                    ui.end_row();
                }
                if request.kind.is_ros2() {
                    let l = ui.label("Domain");
                    ui.add(TextEdit::singleline(&mut request.domain).desired_width(80.0))
                        .labelled_by(l.id);
                    ui.end_row();
                    let l = ui.label("Namespace");
                    ui.add(
                        TextEdit::singleline(&mut request.namespace)
                            .hint_text("/robot1 (empty: none)")
                            .desired_width(330.0),
                    )
                    .labelled_by(l.id);
                    ui.end_row();
                    ui.label("");
                    ui.checkbox(
                        &mut request.publish_markers,
                        "Publish victims and features to ROS tools (MarkerArray)",
                    );
                    ui.end_row();
                    ui.label("");
                    ui.checkbox(
                        &mut request.cmd_vel_stamped,
                        "Drive with TwistStamped on cmd_vel (else Twist)",
                    );
                    ui.end_row();
                    if request.publish_markers {
                        let l = ui.label("Markers topic");
                        ui.add(
                            TextEdit::singleline(&mut request.markers_topic).desired_width(330.0),
                        )
                        .labelled_by(l.id);
                        ui.end_row();
                    }
                }
            });
        let hint = match request.kind {
            RobotKind::RescueLink => "The robot runs Rescue Station's link (rescue/<id>/…).",
            RobotKind::Ros2 => {
                "rmw_zenoh: give the router's endpoint (rmw_zenoh's default is port 7447)."
            }
            RobotKind::Ros2Bridge => "A DDS robot: give its zenoh-bridge-ros2dds endpoint.",
        };
        ui.label(RichText::new(hint).color(Color32::from_gray(170)));
        if let Some(e) = error {
            ui.label(RichText::new(e).color(Color32::from_rgb(255, 120, 100)));
        }
        ui.horizontal(|ui| {
            if ui.button(RichText::new(CONNECT_LABEL).strong()).clicked() {
                action = Some(ConnectAction::Connect(request.clone()));
            }
            if ui.button("Cancel").clicked() {
                action = Some(ConnectAction::Cancel);
            }
        });
    });
    if action.is_none() && modal.should_close() {
        action = Some(ConnectAction::Cancel);
    }
    action
}
