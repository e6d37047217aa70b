//! PNG output of rendered frames (for docs and debugging), written atomically.

use crate::camera::Frame;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why an image could not be written.
#[derive(Debug, Error)]
pub enum ImageError {
    /// Filesystem error.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// PNG encoder error.
    #[error("{path}: PNG encoding failed: {message}")]
    Encode {
        /// File.
        path: PathBuf,
        /// Cause.
        message: String,
    },
    /// Pixel buffer of the wrong size.
    #[error("image {width}x{height} needs {expected} pixels, got {found}")]
    Size {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// Pixels expected.
        expected: usize,
        /// Pixels given.
        found: usize,
    },
}

/// Background colour of pixels without a return.
pub const BACKGROUND: [f32; 3] = [0.12, 0.13, 0.16];

/// Writes an 8-bit RGB PNG atomically (temporary file in the same folder, then rename).
///
/// # Errors
/// [`ImageError`] naming the file.
pub fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    rgb: &[[f32; 3]],
) -> Result<(), ImageError> {
    if rgb.len() != width * height {
        return Err(ImageError::Size {
            width,
            height,
            expected: width * height,
            found: rgb.len(),
        });
    }
    let io = |source| ImageError::Io {
        path: path.to_owned(),
        source,
    };
    let enc = |e: png::EncodingError| ImageError::Encode {
        path: path.to_owned(),
        message: e.to_string(),
    };
    edf_data::atomic::write_atomically(path, |file| {
        let mut e = png::Encoder::new(file, width as u32, height as u32);
        e.set_color(png::ColorType::Rgb);
        e.set_depth(png::BitDepth::Eight);
        let mut w = e.write_header()?;
        let bytes: Vec<u8> = rgb
            .iter()
            .flat_map(|c| c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
            .collect();
        w.write_image_data(&bytes)?;
        w.finish()
    })
    .map_err(|e| match e {
        edf_data::atomic::AtomicError::Io { source, .. } => io(source),
        edf_data::atomic::AtomicError::Inner(e) => enc(e),
    })
}

/// Writes a frame's shaded colours as a PNG (pixels without a return get [`BACKGROUND`]).
///
/// # Errors
/// [`ImageError`] naming the file.
pub fn write_frame_png(path: &Path, frame: &Frame) -> Result<(), ImageError> {
    let rgb: Vec<[f32; 3]> = frame
        .rgb
        .iter()
        .zip(&frame.depth)
        .map(|(c, &d)| if d > 0.0 { *c } else { BACKGROUND })
        .collect();
    write_png(path, frame.width(), frame.height(), &rgb)
}
