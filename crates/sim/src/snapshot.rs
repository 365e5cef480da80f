//! PNG snapshots of rendered views and tactile images, for people to look at.

use std::io::BufWriter;
use std::path::Path;

use tactile_io::payload::RgbImage;

/// Why a snapshot could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    /// Creating or writing the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// PNG encoding failed.
    #[error("{path}: PNG encoding: {source}")]
    Encode {
        /// The file.
        path: String,
        /// The encoder's error.
        #[source]
        source: png::EncodingError,
    },
}

/// Writes `image` as an 8-bit RGB PNG; `scale` repeats each pixel `scale x scale` times so small
/// images stay visible.
pub fn save_png(path: impl AsRef<Path>, image: &RgbImage, scale: u32) -> Result<(), SnapshotError> {
    let path = path.as_ref();
    let name = path.display().to_string();
    let s = scale.max(1);
    let (w, h) = (image.width(), image.height());
    let mut data = Vec::with_capacity((w * h * 3 * s * s) as usize);
    for y in 0..h * s {
        for x in 0..w * s {
            let i = (((y / s) * w + x / s) * 3) as usize;
            data.extend_from_slice(&image.data()[i..i + 3]);
        }
    }
    let file = std::fs::File::create(path).map_err(|source| SnapshotError::Io { path: name.clone(), source })?;
    let mut enc = png::Encoder::new(BufWriter::new(file), w * s, h * s);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let enc_err = |source: png::EncodingError| SnapshotError::Encode { path: name.clone(), source };
    let mut writer = enc.write_header().map_err(enc_err)?;
    writer.write_image_data(&data).map_err(enc_err)?;
    writer.finish().map_err(enc_err)
}
