//! Camera frames for the operator: a compressed image (JPEG or PNG, as `sensor_msgs/CompressedImage`
//! carries it) decoded off the GUI thread into RGBA pixels the camera panel uploads as a texture.

use std::sync::Arc;
use std::time::Instant;

use crate::mapping::geometry::Pose2;

/// Largest image accepted, per side (a bogus header must not make us allocate gigabytes).
pub const MAX_SIDE: u32 = 4096;

/// Why a frame could not be shown.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The declared format is not one we decode.
    #[error("image format {0:?} is not supported (jpeg or png)")]
    Format(String),
    /// The bytes did not decode.
    #[error("the {format} image does not decode: {error}")]
    Decode {
        /// Declared format.
        format: String,
        /// The decoder's message.
        error: String,
    },
    /// Too large.
    #[error("image of {width}×{height} pixels is larger than {MAX_SIDE} per side")]
    TooLarge {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
}

/// One decoded camera frame.
#[derive(Clone, Debug)]
pub struct CameraFrame {
    /// Where it came from (a ROS topic).
    pub topic: String,
    /// Counts frames on this stream: the panel re-uploads its texture when it changes.
    pub seq: u64,
    /// The sender's stamp, seconds.
    pub stamp_s: f64,
    /// When it arrived here.
    pub received: Instant,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// RGBA, row-major from the top-left, `width * height * 4` bytes.
    pub rgba: Vec<u8>,
    /// How [`CameraFrame::data`] is compressed: `jpeg` or `png` (as the sender named it).
    pub format: String,
    /// The compressed image exactly as received: what a marker keeps as its evidence.
    pub data: Arc<[u8]>,
    /// The robot's pose in its map frame when the frame was taken, when the sender says.
    pub robot_pose_in_map: Option<Pose2>,
}

impl CameraFrame {
    /// A frame decoded from `data` (`format` as in [`decode`]); `topic`, `seq`, `stamp_s` and
    /// `received` as in the struct.
    pub fn decode_from(
        topic: impl Into<String>,
        seq: u64,
        stamp_s: f64,
        received: Instant,
        format: &str,
        data: Arc<[u8]>,
    ) -> Result<Self, CameraError> {
        let (width, height, rgba) = decode(format, &data)?;
        Ok(Self {
            topic: topic.into(),
            seq,
            stamp_s,
            received,
            width,
            height,
            rgba,
            format: normalized_format(format, &data).to_string(),
            data,
            robot_pose_in_map: None,
        })
    }
}

/// `"jpeg"` or `"png"` for a declared format (or, when it names no codec, the bytes' magic).
pub fn normalized_format(format: &str, bytes: &[u8]) -> &'static str {
    let f = format.to_ascii_lowercase();
    if f.contains("png") && !f.contains("jpeg") && !f.contains("jpg") {
        "png"
    } else if f.contains("jpeg") || f.contains("jpg") || bytes.starts_with(&[0xff, 0xd8]) {
        "jpeg"
    } else if bytes.starts_with(b"\x89PNG") {
        "png"
    } else {
        "jpeg"
    }
}

/// Decodes a compressed image. `format` is `sensor_msgs/CompressedImage.format`: `jpeg`, `png`, or
/// the image_transport form `rgb8; jpeg compressed bgr8`. The bytes decide when the format names
/// no codec.
pub fn decode(format: &str, bytes: &[u8]) -> Result<(u32, u32, Vec<u8>), CameraError> {
    let f = format.to_ascii_lowercase();
    let codec = if f.contains("jpeg") || f.contains("jpg") {
        Some(image::ImageFormat::Jpeg)
    } else if f.contains("png") {
        Some(image::ImageFormat::Png)
    } else if f.trim().is_empty() {
        None
    } else {
        return Err(CameraError::Format(format.to_string()));
    };
    let decode_err = |e: image::ImageError| CameraError::Decode {
        format: if format.is_empty() { "unnamed" } else { format }.to_string(),
        error: e.to_string(),
    };
    let open = || match codec {
        Some(c) => Ok(image::ImageReader::with_format(
            std::io::Cursor::new(bytes),
            c,
        )),
        None => image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| decode_err(image::ImageError::IoError(e))),
    };
    let (width, height) = open()?.into_dimensions().map_err(decode_err)?;
    if width > MAX_SIDE || height > MAX_SIDE || width == 0 || height == 0 {
        return Err(CameraError::TooLarge { width, height });
    }
    let img = open()?.decode().map_err(decode_err)?.to_rgba8();
    Ok((width, height, img.into_raw()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg(w: u32, h: u32) -> Vec<u8> {
        let img =
            image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 4) as u8, (y * 4) as u8, 90]));
        let mut out = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 95)
            .encode_image(&img)
            .unwrap();
        out
    }

    #[test]
    fn jpeg_and_png_decode_to_rgba() {
        let (w, h, px) = decode("rgb8; jpeg compressed bgr8", &jpeg(64, 48)).unwrap();
        assert_eq!((w, h, px.len()), (64, 48, 64 * 48 * 4));
        // Lossy, but close: pixel (40, 20) was (160, 80, 90).
        let k = ((20 * 64 + 40) * 4) as usize;
        let got = &px[k..k + 3];
        for (g, want) in got.iter().zip([160u8, 80, 90]) {
            assert!(g.abs_diff(want) < 12, "{got:?}");
        }
        let mut png = Vec::new();
        image::RgbaImage::from_pixel(3, 2, image::Rgba([1, 2, 3, 255]))
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        assert_eq!(decode("png", &png).unwrap().2[..4], [1, 2, 3, 255]);
        assert_eq!(decode("", &png).unwrap().0, 3, "the bytes decide");
    }

    #[test]
    fn bad_images_are_named_errors() {
        assert!(matches!(
            decode("bmp", &[0; 10]),
            Err(CameraError::Format(_))
        ));
        let truncated = &jpeg(64, 48)[..200];
        let e = decode("jpeg", truncated).unwrap_err();
        assert!(e.to_string().contains("does not decode"), "{e}");
        assert!(decode("jpeg", &[]).is_err());
    }
}
