//! Evidence on markers: what the station knows at the moment a victim or feature is dropped —
//! the time on the robot's timeline, the robot's pose, the recording the moment is in, and the
//! camera frame when it is fresh ([`PICTURE_MAX_AGE_S`]) — as a
//! [`crate::session::annotations::Evidence`] kept with the marker in the session file.

use std::time::Instant;

use image::RgbImage;

use crate::mapping::camera::CameraFrame;
use crate::session::annotations::{Evidence, MAX_PICTURE_BYTES, Picture};
use crate::station::app_state::RobotView;

/// A camera frame older than this is not evidence of what the operator saw (the Camera panel
/// flags it STALE after the same time).
pub const PICTURE_MAX_AGE_S: f64 = 2.0;
/// A thumbnail made from a larger frame is at most this wide.
pub const THUMBNAIL_MAX_WIDTH: u32 = 480;

/// Why a frame could not become a picture.
#[derive(Debug, thiserror::Error)]
pub enum PictureError {
    /// The frame's pixels do not match its size (never for frames the station decoded).
    #[error("the camera frame has {got} bytes of pixels for {width}×{height}")]
    Pixels {
        /// Bytes present.
        got: usize,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// The JPEG encoder failed.
    #[error("cannot encode the picture: {0}")]
    Encode(String),
}

/// A JPEG thumbnail of `frame`: its own JPEG bytes when they fit in [`MAX_PICTURE_BYTES`] (the
/// picture is then exactly the frame the operator saw), else re-encoded from its pixels, smaller
/// and at lower quality until it fits. PNG frames are always re-encoded.
pub fn picture_from_frame(frame: &CameraFrame) -> Result<Picture, PictureError> {
    let source = frame.topic.clone();
    if frame.format == "jpeg"
        && frame.data.len() <= MAX_PICTURE_BYTES
        && frame.data.starts_with(&[0xff, 0xd8])
    {
        return Ok(Picture {
            width: frame.width,
            height: frame.height,
            time: frame.stamp_s,
            source,
            jpeg: frame.data.to_vec(),
        });
    }
    let (w, h) = (frame.width, frame.height);
    let need = w as usize * h as usize * 4;
    if frame.rgba.len() != need || w == 0 || h == 0 {
        return Err(PictureError::Pixels {
            got: frame.rgba.len(),
            width: w,
            height: h,
        });
    }
    let mut rgb = RgbImage::from_fn(w, h, |x, y| {
        let k = (y as usize * w as usize + x as usize) * 4;
        let p = frame.rgba.get(k..k + 3).unwrap_or(&[0, 0, 0]);
        image::Rgb([p[0], p[1], p[2]])
    });
    if w > THUMBNAIL_MAX_WIDTH {
        let nh = (u64::from(h) * u64::from(THUMBNAIL_MAX_WIDTH) / u64::from(w)).max(1) as u32;
        rgb = image::imageops::resize(
            &rgb,
            THUMBNAIL_MAX_WIDTH,
            nh,
            image::imageops::FilterType::Triangle,
        );
    }
    let mut quality = 85u8;
    loop {
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, quality)
            .encode_image(&rgb)
            .map_err(|e| PictureError::Encode(e.to_string()))?;
        if jpeg.len() <= MAX_PICTURE_BYTES {
            return Ok(Picture {
                width: rgb.width(),
                height: rgb.height(),
                time: frame.stamp_s,
                source,
                jpeg,
            });
        }
        if quality > 40 {
            quality -= 15;
        } else if rgb.width() > 80 {
            let (nw, nh) = ((rgb.width() / 2).max(1), (rgb.height() / 2).max(1));
            rgb = image::imageops::resize(&rgb, nw, nh, image::imageops::FilterType::Triangle);
        } else {
            return Err(PictureError::Encode(format!(
                "{} bytes even at {}×{}",
                jpeg.len(),
                rgb.width(),
                rgb.height()
            )));
        }
    }
}

/// True when `frame` shows what the robot saw at most [`PICTURE_MAX_AGE_S`] before the robot's
/// present: by its arrival for a live robot, by its stamp against the replay's time in a replay.
pub fn is_fresh(frame: &CameraFrame, robot: &RobotView, now: Instant) -> bool {
    match &robot.timeline {
        Some(t) if t.replay => {
            let age = t.time_s - frame.stamp_s;
            // A frame stamped a little after the scan it is shown with is the same moment.
            (-0.25..=PICTURE_MAX_AGE_S).contains(&age)
        }
        _ => now.saturating_duration_since(frame.received).as_secs_f64() <= PICTURE_MAX_AGE_S,
    }
}

/// The evidence of `robot` at this moment (everything it knows; the picture only when fresh).
/// Empty for a robot with no present (a saved session's robot, looked at after the run): its
/// path's end is no moment the operator saw.
pub fn capture(robot: &RobotView, now: Instant) -> Evidence {
    let Some(timeline) = robot.timeline.as_ref() else {
        return Evidence::default();
    };
    let time = Some(timeline.time_s).filter(|t| t.is_finite());
    let timeline = Some(timeline);
    let picture = robot
        .camera
        .as_deref()
        .filter(|f| is_fresh(f, robot, now))
        .and_then(|f| match picture_from_frame(f) {
            Ok(p) => Some(p),
            Err(e) => {
                tracing::warn!("marker picture from {}: {e}", f.topic);
                None
            }
        });
    Evidence {
        time,
        offset_s: timeline.and_then(|t| t.offset_s).filter(|t| t.is_finite()),
        pose: robot
            .pose()
            .filter(crate::mapping::geometry::Pose2::is_finite),
        recording: timeline
            .and_then(|t| t.recording.as_ref())
            .map(|p| p.display().to_string()),
        picture,
    }
}

/// "00:12:31": hours, minutes and seconds of a moment in a recording.
pub fn format_offset(seconds: f64) -> String {
    crate::export::briefing::format_hms(seconds)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::station::app_state::Timeline;
    use std::sync::Arc;
    use std::time::Duration;

    fn jpeg(w: u32, h: u32, noise: bool) -> Vec<u8> {
        let mut x: u32 = 7;
        let img = RgbImage::from_fn(w, h, |px, py| {
            if noise {
                x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                image::Rgb([(x >> 24) as u8, (x >> 16) as u8, (x >> 8) as u8])
            } else {
                image::Rgb([(px % 256) as u8, (py % 256) as u8, 90])
            }
        });
        let mut out = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 95)
            .encode_image(&img)
            .unwrap();
        out
    }

    fn frame(data: Vec<u8>, received: Instant, stamp: f64) -> CameraFrame {
        CameraFrame::decode_from(
            "rescue/r1/camera",
            1,
            stamp,
            received,
            "jpeg",
            Arc::from(data),
        )
        .unwrap()
    }

    #[test]
    fn a_small_frame_is_kept_as_it_came_and_a_big_one_is_shrunk_below_the_limit() {
        let small = jpeg(320, 240, false);
        let p = picture_from_frame(&frame(small.clone(), Instant::now(), 5.0)).unwrap();
        assert_eq!(p.jpeg, small, "the picture is the frame");
        assert_eq!((p.width, p.height, p.time), (320, 240, 5.0));
        let big = jpeg(1280, 960, true);
        assert!(big.len() > MAX_PICTURE_BYTES);
        let p = picture_from_frame(&frame(big, Instant::now(), 5.0)).unwrap();
        assert!(p.jpeg.len() <= MAX_PICTURE_BYTES, "{} bytes", p.jpeg.len());
        assert!(p.width <= THUMBNAIL_MAX_WIDTH && p.width * 3 == p.height * 4);
        assert!(crate::mapping::camera::decode("jpeg", &p.jpeg).is_ok());
    }

    #[test]
    fn evidence_takes_the_timeline_the_pose_and_only_a_fresh_picture() {
        let now = Instant::now();
        let mut r = RobotView::new("r1", "Robot one");
        r.path
            .push(100.0, crate::mapping::geometry::Pose2::new(1.0, 2.0, 0.3));
        r.timeline = Some(Timeline {
            time_s: 100.4,
            offset_s: Some(12.4),
            recording: Some("/rec/run.mcap".into()),
            replay: false,
        });
        r.camera = Some(Arc::new(frame(jpeg(64, 48, false), now, 100.3)));
        let e = capture(&r, now + Duration::from_millis(1500));
        assert_eq!(e.time, Some(100.4));
        assert_eq!(e.offset_s, Some(12.4));
        assert_eq!(e.recording.as_deref(), Some("/rec/run.mcap"));
        assert_eq!(e.pose.map(|p| p.x), Some(1.0));
        assert!(e.picture.is_some());
        // 2.5 s after it arrived, the frame is no evidence of the present.
        let e = capture(&r, now + Duration::from_millis(2500));
        assert!(e.picture.is_none() && e.time.is_some());
        // In a replay the stamps decide, whenever the frame was shown.
        if let Some(t) = &mut r.timeline {
            t.replay = true;
            t.time_s = 101.0;
        }
        assert!(capture(&r, now + Duration::from_secs(60)).picture.is_some());
        if let Some(t) = &mut r.timeline {
            t.time_s = 103.0;
        }
        assert!(capture(&r, now).picture.is_none());
        assert_eq!(format_offset(3751.4), "01:02:31");
        // A robot of a saved session has no present: no evidence.
        r.timeline = None;
        assert!(capture(&r, now).is_empty());
    }
}
