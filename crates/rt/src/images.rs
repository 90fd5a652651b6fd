//! Camera images as a consumer takes them (perception's backend, a learned motion policy):
//! the configured camera's size and encoding, anything else refused and counted.

use crate::{ImageReader, ImageSample, Refusals, RtError};
use shm_types::{ImageEncoding, ImageHeader};

/// The images a consumer is built for: the configured camera's size.
pub struct ExpectedImage {
    pub width: u32,
    pub height: u32,
}

impl ExpectedImage {
    /// The next image of `reader` that matches its header and is the camera's, in
    /// `encoding`. Any process may publish images: the others are refused, counted and
    /// skipped.
    pub fn next(
        &self,
        reader: &ImageReader,
        encoding: ImageEncoding,
        refused: &mut Refusals,
    ) -> Result<Option<ImageSample>, RtError> {
        loop {
            match reader.receive() {
                Ok(Some(image)) => match self.check(image.header(), encoding) {
                    Ok(()) => return Ok(Some(image)),
                    Err(why) => refused.log(why),
                },
                Ok(None) => return Ok(None),
                Err(e @ RtError::BadImage { .. }) => refused.log(e),
                Err(e) => return Err(e),
            }
        }
    }

    fn check(&self, h: &ImageHeader, encoding: ImageEncoding) -> Result<(), String> {
        if h.encoding() != Some(encoding) {
            return Err(format!(
                "frame {}: encoding {}, expected {encoding:?}",
                h.header.seq, h.encoding
            ));
        }
        if (h.width, h.height) != (self.width, self.height) {
            return Err(format!(
                "frame {}: {}x{} px, the camera is {}x{}",
                h.header.seq, h.width, h.height, self.width, self.height
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn another_encoding_or_size_is_refused_with_the_frame_named() {
        let camera = ExpectedImage {
            width: 64,
            height: 48,
        };
        let mut h = ImageHeader {
            width: 64,
            height: 48,
            encoding: ImageEncoding::Rgb8 as u32,
            ..Default::default()
        };
        h.header.seq = 9;
        assert_eq!(camera.check(&h, ImageEncoding::Rgb8), Ok(()));
        let e = camera.check(&h, ImageEncoding::SegU8).unwrap_err();
        assert!(e.starts_with("frame 9: encoding"), "{e}");
        h.width = 65;
        let e = camera.check(&h, ImageEncoding::Rgb8).unwrap_err();
        assert!(e.contains("65x48 px, the camera is 64x48"), "{e}");
    }
}
