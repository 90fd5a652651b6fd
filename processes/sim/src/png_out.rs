//! PNG output of the snapshot tool, and the false colours that make depth and
//! segmentation visible to a person.

use anyhow::{Context, Result};
use std::path::Path;

/// Writes an RGB8 image.
pub fn write_rgb(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc
        .write_header()
        .with_context(|| format!("writing {}", path.display()))?;
    w.write_image_data(rgb)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Depth as colour: near yellow, far blue, no hit black; scaled to the image's range.
pub fn depth_false_colour(depth_m: &[f32]) -> Vec<u8> {
    let hits = depth_m.iter().copied().filter(|d| *d > 0.0);
    let (lo, hi) = hits.fold((f32::MAX, 0.0f32), |(lo, hi), d| (lo.min(d), hi.max(d)));
    let span = (hi - lo).max(1e-3);
    depth_m
        .iter()
        .flat_map(|&d| {
            if d <= 0.0 {
                [0, 0, 0]
            } else {
                let t = ((d - lo) / span).clamp(0.0, 1.0);
                [
                    (255.0 * (1.0 - t)) as u8,
                    (220.0 * (1.0 - t) + 40.0 * t) as u8,
                    (60.0 + 195.0 * t) as u8,
                ]
            }
        })
        .collect()
}

/// Segmentation ids as distinct colours (0 black).
pub fn seg_palette(seg: &[u8]) -> Vec<u8> {
    seg.iter()
        .flat_map(|&id| {
            if id == 0 {
                [0, 0, 0]
            } else {
                // A hash spreads neighbouring ids over the colour wheel.
                let h = (id as u32).wrapping_mul(2_654_435_761);
                [
                    (h >> 24) as u8 | 0x40,
                    (h >> 16) as u8 | 0x40,
                    (h >> 8) as u8 | 0x40,
                ]
            }
        })
        .collect()
}
