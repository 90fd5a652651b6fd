//! One camera frame as the network sees it: the wire's RGB8 image area-resampled to the
//! model's square input, depth normalized, segmentation ids mapped to classes. Training
//! (the cache) and run time (the perception backend) call the same functions, so the two
//! can never disagree on what a pixel means.

/// Depth beyond this reads as this, m (the counter and drawer are within ~2 m of the camera).
pub const DEPTH_MAX_M: f32 = 2.5;

/// Segmentation ids of the renderer (kitchen.toml objects 1 and 2; the renderer's fixed
/// parts 100-104), in class order; anything else is class 0 (background).
pub const SEG_IDS: [u8; 7] = [1, 2, 100, 101, 102, 103, 104];
/// Classes: background plus one per id in [`SEG_IDS`].
pub const SEG_CLASSES: usize = SEG_IDS.len() + 1;

/// Joint scale applied before the network: arm joints are radians (about +-3), the two
/// finger joints metres (0-0.04), so the fingers are scaled to the arm's range.
pub const JOINT_SCALE: [f32; 9] = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 25.0, 25.0];

/// The part of the camera image the network sees, as fractions of the image's width
/// (`left`, `right`) and height (`top`, `bottom`); resampled to the square input like the
/// whole image is. Why: at 96 px the whole 256 px image gives an object of the counter
/// 4-8 px and a centimetre half a pixel, and the low level must put the hand within
/// about 3 cm of it (README, "Before the arm moves"). The default is the whole image
/// (every model and cache before it).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Crop {
    pub left: f32,
    pub top: f32,
    pub right: f32,
    pub bottom: f32,
}

/// A crop from input is checked finite ([`Crop::parse`]; a model's by
/// `VtcnConfig::validate`), so equality is total where it is compared.
impl Eq for Crop {}

impl Default for Crop {
    fn default() -> Self {
        Self::WHOLE
    }
}

impl Crop {
    /// The whole image.
    pub const WHOLE: Crop = Crop {
        left: 0.0,
        top: 0.0,
        right: 1.0,
        bottom: 1.0,
    };

    /// `left,top,right,bottom` (fractions of the image), checked.
    pub fn parse(text: &str) -> Result<Crop, String> {
        let v: Vec<f32> = text
            .split(',')
            .map(|t| t.trim().parse::<f32>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("crop {text:?}: {e}"))?;
        let [left, top, right, bottom] = v[..] else {
            return Err(format!(
                "crop {text:?}: four fractions left,top,right,bottom"
            ));
        };
        let crop = Crop {
            left,
            top,
            right,
            bottom,
        };
        crop.check()?;
        Ok(crop)
    }

    /// Within the image and not empty (every value finite).
    pub fn check(&self) -> Result<(), String> {
        let inside =
            |a: f32, b: f32| a.is_finite() && b.is_finite() && 0.0 <= a && a < b && b <= 1.0;
        if inside(self.left, self.right) && inside(self.top, self.bottom) {
            Ok(())
        } else {
            Err(format!(
                "crop {self:?}: needs 0 <= left < right <= 1 and 0 <= top < bottom <= 1"
            ))
        }
    }

    /// Whether this is the whole image.
    pub fn is_whole(&self) -> bool {
        *self == Self::WHOLE
    }

    /// The source pixels `[start, end)` of the crop along x and along y of a
    /// `width x height` image.
    fn pixels(&self, width: usize, height: usize) -> ((f32, f32), (f32, f32)) {
        let (w, h) = (width as f32, height as f32);
        (
            (self.left * w, self.right * w),
            (self.top * h, self.bottom * h),
        )
    }
}

/// Source pixel span `[x0, x1)` (fractional) covered by output pixel `i` of `n_out` when
/// the source `[start, end)` maps onto the output.
fn span(i: usize, (start, end): (f32, f32), n_out: usize) -> (f32, f32) {
    let s = (end - start) / n_out as f32;
    (start + i as f32 * s, start + (i + 1) as f32 * s)
}

/// Area-average resampling of `crop` of an interleaved RGB8 image (rows `stride` bytes
/// apart) to `out x out` RGB8, channel-major (`[c][y][x]`): exact box filtering
/// (fractional edge weights), so any input size maps to any output. The cache stores
/// exactly these bytes and a running backend computes the same ones.
pub fn resample_rgb(
    pixels: &[u8],
    width: usize,
    height: usize,
    stride: usize,
    crop: &Crop,
    out: usize,
) -> Vec<u8> {
    let mut dst = vec![0u8; 3 * out * out];
    if width == 0 || height == 0 || pixels.len() < stride * (height - 1) + 3 * width {
        return dst;
    }
    let (along_x, along_y) = crop.pixels(width, height);
    for oy in 0..out {
        let (y0, y1) = span(oy, along_y, out);
        for ox in 0..out {
            let (x0, x1) = span(ox, along_x, out);
            let mut acc = [0f32; 3];
            let mut total = 0f32;
            let mut y = y0.floor() as usize;
            while (y as f32) < y1 && y < height {
                let wy = (y1.min(y as f32 + 1.0) - y0.max(y as f32)).max(0.0);
                let mut x = x0.floor() as usize;
                while (x as f32) < x1 && x < width {
                    let wx = (x1.min(x as f32 + 1.0) - x0.max(x as f32)).max(0.0);
                    let w = wx * wy;
                    let p = &pixels[y * stride + 3 * x..y * stride + 3 * x + 3];
                    for c in 0..3 {
                        acc[c] += w * p[c] as f32;
                    }
                    total += w;
                    x += 1;
                }
                y += 1;
            }
            for c in 0..3 {
                dst[c * out * out + oy * out + ox] = (acc[c] / total.max(1e-6)).round() as u8;
            }
        }
    }
    dst
}

/// Metric depth (f32 per pixel, row-major) of `crop` to `out x out` in [0, 1] of
/// [`DEPTH_MAX_M`], quantized to u8 for the cache: nearest sample at each output pixel's
/// centre (averaging across an object's edge would invent depths that exist nowhere).
pub fn depth_target(
    depth_m: &[f32],
    width: usize,
    height: usize,
    crop: &Crop,
    out: usize,
) -> Vec<u8> {
    sample_nearest(width, height, crop, out, |x, y| {
        let d = depth_m.get(y * width + x).copied().unwrap_or(0.0);
        let d = if d.is_finite() { d } else { DEPTH_MAX_M };
        (d.clamp(0.0, DEPTH_MAX_M) / DEPTH_MAX_M * 255.0).round() as u8
    })
}

/// Segmentation ids of `crop` to classes at `out x out` (nearest sample at each pixel's
/// centre).
pub fn seg_target(ids: &[u8], width: usize, height: usize, crop: &Crop, out: usize) -> Vec<u8> {
    sample_nearest(width, height, crop, out, |x, y| {
        seg_class(ids.get(y * width + x).copied().unwrap_or(0))
    })
}

/// The segmentation classes' names, by class (0 the background): the kitchen's objects in
/// config order, then the renderer's fixed parts ([`SEG_IDS`]).
pub const SEG_CLASS_NAMES: [&str; SEG_CLASSES] = [
    "background",
    "object1",
    "object2",
    "robot",
    "drawer",
    "handle",
    "counter",
    "pedestal",
];

/// The class of a name in [`SEG_CLASS_NAMES`] (not the background); an error names them.
pub fn seg_class_of_name(name: &str) -> Result<u8, String> {
    SEG_CLASS_NAMES
        .iter()
        .skip(1)
        .position(|&n| n == name)
        .map(|i| (i + 1) as u8)
        .ok_or_else(|| {
            format!(
                "{name:?} is not a segmentation class ({})",
                SEG_CLASS_NAMES[1..].join(", ")
            )
        })
}

/// The class of a renderer segmentation id.
pub fn seg_class(id: u8) -> u8 {
    SEG_IDS
        .iter()
        .position(|&s| s == id)
        .map_or(0, |i| (i + 1) as u8)
}

fn sample_nearest(
    width: usize,
    height: usize,
    crop: &Crop,
    out: usize,
    at: impl Fn(usize, usize) -> u8,
) -> Vec<u8> {
    let mut dst = vec![0u8; out * out];
    if width == 0 || height == 0 {
        return dst;
    }
    // The whole image computes exactly what it did before crops existed.
    let centre = |i: usize, (start, end): (f32, f32), n: usize| {
        ((start + (i as f32 + 0.5) * (end - start) / out as f32) as usize).min(n - 1)
    };
    let (along_x, along_y) = crop.pixels(width, height);
    for oy in 0..out {
        let y = centre(oy, along_y, height);
        for ox in 0..out {
            let x = centre(ox, along_x, width);
            dst[oy * out + ox] = at(x, y);
        }
    }
    dst
}

/// The 9 joint positions scaled for the network.
pub fn joints_input(position: &[f64; 9]) -> [f32; 9] {
    let mut j = [0f32; 9];
    for i in 0..9 {
        j[i] = position[i] as f32 * JOINT_SCALE[i];
    }
    j
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_segmentation_class_is_named_as_the_table_says() {
        assert_eq!(seg_class_of_name("object1"), Ok(1));
        assert_eq!(seg_class_of_name("handle"), Ok(5));
        assert_eq!(seg_class(SEG_IDS[4]), 5, "the renderer's handle id");
        for bad in ["background", "sugar_box", ""] {
            let err = seg_class_of_name(bad).unwrap_err();
            assert!(err.contains("object1, object2, robot"), "{err}");
        }
    }

    #[test]
    fn resampling_averages_areas_exactly() {
        // 4x2 image: left half black, right half white; to 2x2 it is 0 and 1.
        let mut px = vec![0u8; 4 * 2 * 3];
        for y in 0..2 {
            for x in 2..4 {
                for c in 0..3 {
                    px[y * 12 + 3 * x + c] = 255;
                }
            }
        }
        let out = resample_rgb(&px, 4, 2, 12, &Crop::WHOLE, 2);
        assert_eq!(&out[0..4], &[0, 255, 0, 255]);
        // A non-integer ratio (3 -> 2) weights the middle column half to each side.
        let px = [0u8, 0, 0, 255, 255, 255, 0, 0, 0];
        let out = resample_rgb(&px, 3, 1, 9, &Crop::WHOLE, 2);
        assert_eq!(out[0], 85, "{out:?}");
    }

    #[test]
    fn classes_and_depth_are_mapped() {
        assert_eq!(seg_class(0), 0);
        assert_eq!(seg_class(1), 1);
        assert_eq!(seg_class(104), 7);
        assert_eq!(seg_class(57), 0);
        let d = depth_target(&[0.0, DEPTH_MAX_M, f32::NAN, 10.0], 2, 2, &Crop::WHOLE, 2);
        assert_eq!(d, vec![0, 255, 255, 255]);
    }

    #[test]
    fn a_crop_is_resampled_alone() {
        // 4x4 image, pixel value = 10 * x + y on every channel; its right bottom quarter
        // (x, y in 2..4) to 2x2 is exactly those four pixels, and to 1x1 their mean.
        let mut px = vec![0u8; 4 * 4 * 3];
        for y in 0..4 {
            for x in 0..4 {
                for c in 0..3 {
                    px[y * 12 + 3 * x + c] = (10 * x + y) as u8;
                }
            }
        }
        let quarter = Crop::parse("0.5, 0.5, 1, 1").unwrap();
        let out = resample_rgb(&px, 4, 4, 12, &quarter, 2);
        assert_eq!(&out[0..4], &[22, 32, 23, 33]);
        let out = resample_rgb(&px, 4, 4, 12, &quarter, 1);
        assert_eq!(out[0], 28, "{out:?}");
        let ids: Vec<u8> = (0..16).collect();
        assert_eq!(seg_target(&ids, 4, 4, &quarter, 2), vec![0; 4]);
        let classes: Vec<u8> = (0..16).map(|i| if i == 10 { 1 } else { 0 }).collect();
        assert_eq!(seg_target(&classes, 4, 4, &quarter, 2), vec![1, 0, 0, 0]);
        // The whole image samples as before the crop existed.
        assert_eq!(
            seg_target(&classes, 4, 4, &Crop::WHOLE, 2),
            vec![0, 0, 0, 0]
        );
        assert_eq!(seg_target(&classes, 4, 4, &Crop::WHOLE, 4)[10], 1);
    }

    #[test]
    fn crops_outside_the_image_or_empty_are_refused() {
        for bad in [
            "0,0,1",
            "0,0,1,1.5",
            "0.5,0,0.5,1",
            "0,0.6,1,0.2",
            "nan,0,1,1",
            "a,0,1,1",
        ] {
            assert!(Crop::parse(bad).is_err(), "{bad}");
        }
        assert!(Crop::parse("0,0,1,1").unwrap().is_whole());
    }
}
