//! Raw and compressed images as cameras put them in messages (Foxglove's `RawImage` in our
//! recordings, ROS 2's `sensor_msgs/Image` and `CompressedImage` from a robot), checked
//! before a pixel is read: sides bounded, rows of `step` bytes that fit the data, an
//! encoding the use takes. Colour becomes packed RGB, depth a [`DepthImage`].

use crate::depth::{DepthData, DepthImage};

/// The longest side of an image taken, pixels.
pub const MAX_SIDE_PX: u32 = 8192;
/// How much longer one side of an image may be than the other.
pub const MAX_ASPECT: u32 = 8;

/// Why an image was not taken, with a short reason to count it by.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refused {
    pub reason: &'static str,
    pub why: String,
}

impl Refused {
    pub fn new(reason: &'static str, why: impl Into<String>) -> Refused {
        Refused { reason, why: why.into() }
    }
}

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({})", self.why, self.reason)
    }
}

/// Packed RGB, `width * height * 3` bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Colour {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// An uncompressed image as a message gives it: its size, encoding and rows of
/// `width * bpp` bytes `step` apart.
pub struct RawImage<'a> {
    pub width: u32,
    pub height: u32,
    pub encoding: &'a str,
    pub big_endian: bool,
    step: usize,
    bpp: usize,
    data: &'a [u8],
}

/// The colour encodings taken, with their bytes per pixel.
fn colour_bpp(encoding: &str) -> Option<usize> {
    match encoding {
        "rgb8" | "bgr8" => Some(3),
        "rgba8" | "bgra8" => Some(4),
        "mono8" | "8UC1" => Some(1),
        _ => None,
    }
}

/// The depth encodings taken: 16-bit millimetres, 32-bit float metres.
fn depth_bpp(encoding: &str) -> Option<usize> {
    match encoding {
        "16UC1" | "mono16" => Some(2),
        "32FC1" => Some(4),
        _ => None,
    }
}

/// Checks a side: 1 to [`MAX_SIDE_PX`].
fn side(name: &str, n: u64) -> Result<u32, Refused> {
    u32::try_from(n)
        .ok()
        .filter(|n| (1..=MAX_SIDE_PX).contains(n))
        .ok_or_else(|| Refused::new("image_size", format!("{name} {n} (want 1-{MAX_SIDE_PX})")))
}

/// Checks both sides and their aspect.
pub fn check_sides(width: u64, height: u64) -> Result<(u32, u32), Refused> {
    let (width, height) = (side("width", width)?, side("height", height)?);
    if width.max(height) > MAX_ASPECT * width.min(height) {
        return Err(Refused::new(
            "image_size",
            format!("{width}x{height} is no camera image (sides more than {MAX_ASPECT}:1)"),
        ));
    }
    Ok((width, height))
}

impl<'a> RawImage<'a> {
    /// Checks an image of `what` ("colour" or "depth") before any pixel is read.
    pub fn new(
        what: &str,
        (width, height): (u64, u64),
        encoding: &'a str,
        big_endian: bool,
        step: u64,
        data: &'a [u8],
    ) -> Result<RawImage<'a>, Refused> {
        let (width, height) = check_sides(width, height)?;
        let (bpp, want) = if what == "depth" {
            (depth_bpp(encoding), "16UC1, mono16 or 32FC1")
        } else {
            (colour_bpp(encoding), "rgb8, bgr8, rgba8, bgra8 or mono8")
        };
        let bpp =
            bpp.ok_or_else(|| Refused::new("image_encoding", format!("{what} encoding {encoding} (want {want})")))?;
        // Sides are bounded, so the row fits; a step beyond the data is refused.
        let row = width as usize * bpp;
        let fits = usize::try_from(step).ok().and_then(|st| st.checked_mul(height as usize).map(|n| (st, n)));
        let step = match fits {
            Some((st, n)) if st >= row && data.len() >= n => st,
            _ => {
                return Err(Refused::new(
                    "image_size",
                    format!("{} bytes for {width}x{height} {encoding} step {step}", data.len()),
                ))
            }
        };
        Ok(RawImage { width, height, encoding, big_endian, step, bpp, data })
    }

    fn rows(&self) -> impl Iterator<Item = &[u8]> {
        let row = self.width as usize * self.bpp;
        (0..self.height as usize).map(move |j| &self.data[j * self.step..j * self.step + row])
    }

    /// Packed RGB from a colour encoding.
    pub fn colour(&self) -> Colour {
        let mut rgb = Vec::with_capacity(self.width as usize * 3 * self.height as usize);
        for r in self.rows() {
            match self.encoding {
                "bgr8" => rgb.extend(r.chunks_exact(3).flat_map(|c| [c[2], c[1], c[0]])),
                "rgba8" => rgb.extend(r.chunks_exact(4).flat_map(|c| [c[0], c[1], c[2]])),
                "bgra8" => rgb.extend(r.chunks_exact(4).flat_map(|c| [c[2], c[1], c[0]])),
                "mono8" | "8UC1" => rgb.extend(r.iter().flat_map(|&g| [g, g, g])),
                _ => rgb.extend_from_slice(r),
            }
        }
        Colour { width: self.width, height: self.height, rgb }
    }

    /// The depth image of a depth encoding, in its byte order.
    pub fn depth(&self) -> DepthImage {
        let be = self.big_endian;
        let data = if self.bpp == 2 {
            DepthData::Mm16(
                self.rows()
                    .flat_map(|r| {
                        r.chunks_exact(2).map(move |c| {
                            if be {
                                u16::from_be_bytes([c[0], c[1]])
                            } else {
                                u16::from_le_bytes([c[0], c[1]])
                            }
                        })
                    })
                    .collect(),
            )
        } else {
            DepthData::M32(
                self.rows()
                    .flat_map(|r| {
                        r.chunks_exact(4).map(move |c| {
                            let b = [c[0], c[1], c[2], c[3]];
                            if be {
                                f32::from_be_bytes(b)
                            } else {
                                f32::from_le_bytes(b)
                            }
                        })
                    })
                    .collect(),
            )
        };
        DepthImage { width: self.width, height: self.height, data }
    }
}

/// A JPEG or PNG colour image (a ROS `CompressedImage`, whatever its `format` string
/// says: the bytes' own signature decides) as packed RGB.
pub fn decode_compressed(data: &[u8]) -> Result<Colour, Refused> {
    let bad = |why: String| Refused::new("compressed_image", why);
    if data.starts_with(&[0xff, 0xd8, 0xff]) {
        let mut d = jpeg_decoder::Decoder::new(data);
        d.read_info().map_err(|e| bad(format!("JPEG header: {e}")))?;
        let info = d.info().ok_or_else(|| bad("JPEG without a frame header".into()))?;
        let (width, height) = check_sides(u64::from(info.width), u64::from(info.height))?;
        // The sides are bounded, so this bounds what a forged header makes it allocate.
        d.set_max_decoding_buffer_size(width as usize * height as usize * 4);
        let px = d.decode().map_err(|e| bad(format!("JPEG: {e}")))?;
        let n = width as usize * height as usize;
        let rgb = match info.pixel_format {
            jpeg_decoder::PixelFormat::RGB24 => px,
            jpeg_decoder::PixelFormat::L8 => px.iter().flat_map(|&g| [g, g, g]).collect(),
            jpeg_decoder::PixelFormat::L16 => px.chunks_exact(2).flat_map(|c| [c[0], c[0], c[0]]).collect(),
            jpeg_decoder::PixelFormat::CMYK32 => px
                .chunks_exact(4)
                .flat_map(|c| {
                    let k = 255 - u16::from(c[3]);
                    let f = |v: u8| ((255 - u16::from(v)) * k / 255) as u8;
                    [f(c[0]), f(c[1]), f(c[2])]
                })
                .collect(),
        };
        if rgb.len() != n * 3 {
            return Err(bad(format!("JPEG decoded to {} bytes for {width}x{height}", rgb.len())));
        }
        Ok(Colour { width, height, rgb })
    } else if data.starts_with(b"\x89PNG\r\n\x1a\n") {
        let mut dec = png::Decoder::new_with_limits(data, png::Limits { bytes: 4 * (MAX_SIDE_PX as usize).pow(2) });
        dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
        let mut r = dec.read_info().map_err(|e| bad(format!("PNG header: {e}")))?;
        let (w, h) = (r.info().width, r.info().height);
        let (width, height) = check_sides(u64::from(w), u64::from(h))?;
        let mut buf = vec![0u8; r.output_buffer_size()];
        let frame = r.next_frame(&mut buf).map_err(|e| bad(format!("PNG: {e}")))?;
        let px = &buf[..frame.buffer_size()];
        let rgb: Vec<u8> = match frame.color_type {
            png::ColorType::Rgb => px.to_vec(),
            png::ColorType::Rgba => px.chunks_exact(4).flat_map(|c| [c[0], c[1], c[2]]).collect(),
            png::ColorType::Grayscale => px.iter().flat_map(|&g| [g, g, g]).collect(),
            png::ColorType::GrayscaleAlpha => px.chunks_exact(2).flat_map(|c| [c[0], c[0], c[0]]).collect(),
            png::ColorType::Indexed => return Err(bad("PNG palette not expanded".into())),
        };
        if rgb.len() != width as usize * height as usize * 3 {
            return Err(bad(format!("PNG decoded to {} bytes for {width}x{height}", rgb.len())));
        }
        Ok(Colour { width, height, rgb })
    } else {
        Err(bad(format!("{} bytes that are neither JPEG nor PNG", data.len())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_encodings_become_rgb_and_depth_keeps_its_byte_order() {
        let c = |enc: &str, step: u64, data: &[u8]| {
            RawImage::new("colour", (1, 2), enc, false, step, data).map(|r| r.colour().rgb)
        };
        assert_eq!(c("bgr8", 4, &[1, 2, 3, 0, 4, 5, 6, 0]), Ok(vec![3, 2, 1, 6, 5, 4]));
        assert_eq!(c("mono8", 1, &[7, 9]), Ok(vec![7, 7, 7, 9, 9, 9]));
        assert_eq!(c("rgba8", 4, &[1, 2, 3, 255, 4, 5, 6, 255]), Ok(vec![1, 2, 3, 4, 5, 6]));
        assert_eq!(c("yuv422", 2, &[0; 4]).map_err(|r| r.reason), Err("image_encoding"));
        let be = RawImage::new("depth", (1, 1), "16UC1", true, 2, &[0x07, 0xd0]).expect("depth").depth();
        assert_eq!(be.data, DepthData::Mm16(vec![2000]));
        let le = RawImage::new("depth", (1, 1), "32FC1", false, 4, &1.5f32.to_le_bytes()).expect("depth").depth();
        assert_eq!(le.data, DepthData::M32(vec![1.5]));
        assert_eq!(
            RawImage::new("depth", (1, 1), "rgb8", false, 3, &[0; 3]).err().map(|r| r.reason),
            Some("image_encoding")
        );
    }

    #[test]
    fn compressed_images_decode_by_their_signature() {
        // A 2x1 PNG, red then blue.
        let mut png_bytes = Vec::new();
        {
            let mut e = png::Encoder::new(&mut png_bytes, 2, 1);
            e.set_color(png::ColorType::Rgb);
            e.set_depth(png::BitDepth::Eight);
            e.write_header().expect("header").write_image_data(&[255, 0, 0, 0, 0, 255]).expect("data");
        }
        // A 16x8 red JPEG (ffmpeg's mjpeg encoder, 4:2:0): decoded within JPEG's error.
        let jpeg = include_bytes!("../tests/data/red-16x8.jpg");
        let c = decode_compressed(jpeg).expect("jpeg");
        assert_eq!((c.width, c.height, c.rgb.len()), (16, 8, 16 * 8 * 3));
        assert!(c.rgb.chunks_exact(3).all(|p| p[0] > 230 && p[1] < 25 && p[2] < 25), "{:?}", &c.rgb[..6]);
        let c = decode_compressed(&png_bytes).expect("png");
        assert_eq!((c.width, c.height, c.rgb), (2, 1, vec![255, 0, 0, 0, 0, 255]));
        assert_eq!(decode_compressed(b"GIF89a....").err().map(|r| r.reason), Some("compressed_image"));
        assert_eq!(
            decode_compressed(&[0xff, 0xd8, 0xff, 0xe0, 0, 2]).err().map(|r| r.reason),
            Some("compressed_image")
        );
        assert_eq!(decode_compressed(&png_bytes[..30]).err().map(|r| r.reason), Some("compressed_image"));
    }
}
