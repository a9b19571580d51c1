//! Frame pixels: 8-bit RGB colour and u16 millimetre depth, converted from `sensor_msgs/Image`
//! encodings and from compressed (PNG/JPEG) images, and encoded as PNG with fixed settings.

use crate::error::DecodeError;
use crate::messages::{CompressedImage, CompressedImageView, Image, ImageMessageView, ImageView};

/// Row-major interleaved RGB, 8 bits per channel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    /// `width * height * 3` bytes.
    pub data: Vec<u8>,
}

/// Row-major depth in millimetres; 0 = no return.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    /// `width * height` values, millimetres.
    pub data: Vec<u16>,
}

type R<T> = Result<T, DecodeError>;

fn invalid(field: &'static str, reason: impl Into<String>) -> DecodeError {
    DecodeError::Invalid { field, reason: reason.into() }
}

/// Checks `step` and the data length for `bpp` bytes per pixel; returns the row stride.
fn stride(img: &ImageView<'_>, bpp: usize) -> R<usize> {
    let row = img.width as usize * bpp;
    let step = img.step as usize;
    if step < row {
        return Err(invalid("step", format!("{step} < width {} × {bpp} bytes", img.width)));
    }
    let need = step * img.height.saturating_sub(1) as usize + row;
    if img.height > 0 && img.data.len() < need {
        return Err(DecodeError::Truncated { field: "data", offset: 0, needed: need, available: img.data.len() });
    }
    Ok(step)
}

/// Converts a raw image in `rgb8`, `bgr8`, `rgba8`, `bgra8` or `mono8` to RGB.
pub fn image_to_rgb(img: &Image) -> R<RgbImage> {
    view_to_rgb(&img.view())
}

/// [`image_to_rgb`] of a borrowed image.
pub fn view_to_rgb(img: &ImageView<'_>) -> R<RgbImage> {
    let (bpp, order): (usize, [usize; 3]) = match img.encoding {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" | "8UC1" => (1, [0, 0, 0]),
        other => {
            return Err(invalid(
                "encoding",
                format!("{other:?} is not a colour encoding (rgb8, bgr8, rgba8, bgra8, mono8)"),
            ));
        }
    };
    let step = stride(img, bpp)?;
    let (w, h) = (img.width as usize, img.height as usize);
    let mut data = Vec::with_capacity(w * h * 3);
    if bpp == 3 && order == [0, 1, 2] && step == w * 3 {
        data.extend_from_slice(&img.data[..w * h * 3]);
    } else {
        for y in 0..h {
            let row = &img.data[y * step..y * step + w * bpp];
            for px in row.chunks_exact(bpp) {
                data.extend(order.iter().map(|&c| px[c]));
            }
        }
    }
    Ok(RgbImage { width: img.width, height: img.height, data })
}

/// Converts a raw depth image to millimetres: `16UC1`/`mono16` are multiplied by `mm_per_unit`
/// (1 for millimetre cameras); `32FC1` is metres (REP 118). NaN, Inf and values ≤ 0 become 0
/// (no return); values past 65535 mm saturate.
pub fn image_to_depth_mm(img: &Image, mm_per_unit: f64) -> R<DepthImage> {
    view_to_depth_mm(&img.view(), mm_per_unit)
}

/// [`image_to_depth_mm`] of a borrowed image.
pub fn view_to_depth_mm(img: &ImageView<'_>, mm_per_unit: f64) -> R<DepthImage> {
    let (w, h) = (img.width as usize, img.height as usize);
    let bpp = match img.encoding {
        "16UC1" | "mono16" => 2,
        "32FC1" => 4,
        other => {
            return Err(invalid("encoding", format!("{other:?} is not a depth encoding (16UC1, mono16, 32FC1)")));
        }
    };
    // Sized only once `stride` has checked that the data holds `w × h` pixels.
    let step = stride(img, bpp)?;
    let mut data = Vec::with_capacity(w * h);
    match bpp {
        2 => {
            data.resize(w * h, 0);
            for (y, out) in data.chunks_exact_mut(w.max(1)).enumerate().take(h) {
                let row = &img.data[y * step..y * step + w * 2];
                for (v, px) in out.iter_mut().zip(row.chunks_exact(2)) {
                    *v = u16::from_le_bytes([px[0], px[1]]);
                }
                if img.is_bigendian {
                    out.iter_mut().for_each(|v| *v = v.swap_bytes());
                }
                if mm_per_unit != 1.0 {
                    out.iter_mut().for_each(|v| *v = to_mm(f64::from(*v) * mm_per_unit));
                }
            }
        }
        _ => {
            let be = img.is_bigendian;
            for y in 0..h {
                let row = img.data[y * step..y * step + w * 4].chunks_exact(4).map(|px| {
                    let b = [px[0], px[1], px[2], px[3]];
                    metres_to_mm(if be { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) })
                });
                data.extend(row);
            }
        }
    }
    Ok(DepthImage { width: img.width, height: img.height, data })
}

/// Metres (REP 118 float depth) to millimetres, as [`view_to_depth_mm`] converts `32FC1`.
pub fn metres_to_mm(v: f32) -> u16 {
    to_mm(f64::from(v) * 1000.0)
}

fn to_mm(v: f64) -> u16 {
    if v.is_finite() && v > 0.0 { v.round().min(65535.0) as u16 } else { 0 }
}

/// The payload of a compressed image: image_transport's `compressedDepth` prefixes the PNG with
/// a 12-byte configuration header (format i32, depth quantisation f32 × 2).
fn compressed_payload<'a>(msg: &CompressedImageView<'a>) -> R<&'a [u8]> {
    if msg.format.contains("compressedDepth") {
        let png = msg.data.get(12..).ok_or(DecodeError::Truncated {
            field: "data (compressedDepth header)",
            offset: 0,
            needed: 12,
            available: msg.data.len(),
        })?;
        Ok(png)
    } else {
        Ok(msg.data)
    }
}

fn decode_image(bytes: &[u8]) -> R<image::DynamicImage> {
    image::load_from_memory(bytes).map_err(|e| invalid("data", format!("cannot decode image: {e}")))
}

/// Decodes a JPEG or PNG `CompressedImage` to RGB.
pub fn compressed_to_rgb(msg: &CompressedImage) -> R<RgbImage> {
    compressed_view_to_rgb(&msg.view())
}

/// [`compressed_to_rgb`] of a borrowed message.
pub fn compressed_view_to_rgb(msg: &CompressedImageView<'_>) -> R<RgbImage> {
    let img = decode_image(compressed_payload(msg)?)?.to_rgb8();
    Ok(RgbImage { width: img.width(), height: img.height(), data: img.into_raw() })
}

/// Decodes a 16-bit PNG `CompressedImage` (plain or `compressedDepth`) to millimetres.
pub fn compressed_to_depth_mm(msg: &CompressedImage, mm_per_unit: f64) -> R<DepthImage> {
    compressed_view_to_depth_mm(&msg.view(), mm_per_unit)
}

/// [`compressed_to_depth_mm`] of a borrowed message.
pub fn compressed_view_to_depth_mm(msg: &CompressedImageView<'_>, mm_per_unit: f64) -> R<DepthImage> {
    let img = decode_image(compressed_payload(msg)?)?;
    if !matches!(img, image::DynamicImage::ImageLuma16(_)) {
        return Err(invalid("data", format!("depth must be a 16-bit grey PNG, found {:?}", img.color())));
    }
    let img = img.into_luma16();
    let (width, height) = (img.width(), img.height());
    let mut data = img.into_raw();
    if mm_per_unit != 1.0 {
        data.iter_mut().for_each(|v| *v = to_mm(f64::from(*v) * mm_per_unit));
    }
    Ok(DepthImage { width, height, data })
}

/// PNG bytes of `data` (8-bit samples, or 16-bit ones big endian as PNG stores them) with fixed
/// settings, so that the same pixels give the same bytes: fast compression, adaptive filter —
/// what `image`'s `PngEncoder::new_with_quality(Fast, Adaptive)` writes, without its byte-order
/// copy of 16-bit samples (see the test against it).
fn encode_png(
    data: &[u8],
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
) -> Result<Vec<u8>, image::ImageError> {
    let io = |e: png::EncodingError| image::ImageError::IoError(e.into());
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, width, height);
    encoder.set_color(color);
    encoder.set_depth(depth);
    encoder.set_compression(png::Compression::Fast);
    encoder.set_filter(png::Filter::Adaptive);
    let mut writer = encoder.write_header().map_err(io)?;
    writer.write_image_data(data).map_err(io)?;
    writer.finish().map_err(io)?;
    Ok(out)
}

/// Big-endian bytes of little-endian 16-bit samples (an odd last byte is dropped).
fn le16_to_be(le: &[u8]) -> Vec<u8> {
    // Four samples at a time as one u64 (shifts and masks vectorise with plain SSE2, where a
    // byte shuffle per sample does not).
    const LOW: u64 = 0x00ff_00ff_00ff_00ff;
    let (words, rest) = le.as_chunks::<8>();
    let mut be = vec![[0u8; 8]; words.len()];
    for (b, w) in be.iter_mut().zip(words) {
        let x = u64::from_le_bytes(*w);
        *b = (((x & LOW) << 8) | ((x >> 8) & LOW)).to_le_bytes();
    }
    let mut be = be.into_flattened();
    for pair in rest.as_chunks::<2>().0 {
        be.extend([pair[1], pair[0]]);
    }
    be
}

/// PNG bytes of an RGB image (fast compression, deterministic).
pub fn encode_png_rgb(img: &RgbImage) -> Result<Vec<u8>, image::ImageError> {
    encode_png(&img.data, img.width, img.height, png::ColorType::Rgb, png::BitDepth::Eight)
}

/// 16-bit grey PNG bytes of a depth image.
pub fn encode_png_depth(img: &DepthImage) -> Result<Vec<u8>, image::ImageError> {
    let be: Vec<u8> = img.data.iter().map(|v| v.to_be_bytes()).collect::<Vec<[u8; 2]>>().into_flattened();
    encode_png(&be, img.width, img.height, png::ColorType::Grayscale, png::BitDepth::Sixteen)
}

/// The bytes of [`encode_png_rgb`]`(`[`view_to_rgb`]`(img))`, encoded straight from the message
/// when its pixels need no conversion (`rgb8`, rows not padded); `None` otherwise.
pub fn encode_png_rgb_view(img: &ImageView<'_>) -> Option<Result<Vec<u8>, image::ImageError>> {
    let n = img.width as usize * img.height as usize * 3;
    if img.encoding != "rgb8" || img.step as usize != img.width as usize * 3 || img.data.len() < n {
        return None;
    }
    Some(encode_png(&img.data[..n], img.width, img.height, png::ColorType::Rgb, png::BitDepth::Eight))
}

/// The bytes of [`encode_png_depth`]`(`[`view_to_depth_mm`]`(img, mm_per_unit))`, encoded
/// straight from the message when its samples are millimetres as they are (`16UC1`/`mono16`,
/// `mm_per_unit` 1, rows not padded); `None` otherwise.
pub fn encode_png_depth_view(img: &ImageView<'_>, mm_per_unit: f64) -> Option<Result<Vec<u8>, image::ImageError>> {
    let n = img.width as usize * img.height as usize * 2;
    if !matches!(img.encoding, "16UC1" | "mono16")
        || mm_per_unit != 1.0
        || img.step as usize != img.width as usize * 2
        || img.data.len() < n
    {
        return None;
    }
    let data = &img.data[..n];
    let be =
        if img.is_bigendian { std::borrow::Cow::Borrowed(data) } else { std::borrow::Cow::Owned(le16_to_be(data)) };
    Some(encode_png(&be, img.width, img.height, png::ColorType::Grayscale, png::BitDepth::Sixteen))
}

/// Reads a colour image file's bytes (PNG or JPEG) as RGB.
pub fn decode_rgb_file(bytes: &[u8]) -> R<RgbImage> {
    let img = decode_image(bytes)?.to_rgb8();
    Ok(RgbImage { width: img.width(), height: img.height(), data: img.into_raw() })
}

/// Reads a depth image file: a 16-bit grey PNG or TIFF (× `mm_per_unit` → millimetres) or a
/// 32-bit (or 64-bit) float grey TIFF in metres, converted as `32FC1` is.
pub fn decode_depth_file(bytes: &[u8], mm_per_unit: f64) -> R<DepthImage> {
    if bytes.starts_with(b"II") || bytes.starts_with(b"MM") {
        return decode_depth_tiff(bytes, mm_per_unit);
    }
    compressed_view_to_depth_mm(&CompressedImageView { stamp_ns: 0, format: "png", data: bytes }, mm_per_unit)
}

/// Reads a depth TIFF (see [`decode_depth_file`]).
pub fn decode_depth_tiff(bytes: &[u8], mm_per_unit: f64) -> R<DepthImage> {
    use tiff::decoder::{Decoder, DecodingResult};
    let bad = |e: tiff::TiffError| invalid("data", format!("cannot decode TIFF: {e}"));
    let mut dec = Decoder::new(std::io::Cursor::new(bytes)).map_err(bad)?;
    let (width, height) = dec.dimensions().map_err(bad)?;
    let color = dec.colortype().map_err(bad)?;
    if !matches!(color, tiff::ColorType::Gray(16 | 32 | 64)) {
        return Err(invalid(
            "data",
            format!("depth TIFF must be one 16-bit unsigned or 32-bit float grey sample per pixel, found {color:?}"),
        ));
    }
    let data: Vec<u16> = match dec.read_image().map_err(bad)? {
        DecodingResult::U16(mut v) => {
            if mm_per_unit != 1.0 {
                v.iter_mut().for_each(|d| *d = to_mm(f64::from(*d) * mm_per_unit));
            }
            v
        }
        DecodingResult::F32(v) => v.into_iter().map(metres_to_mm).collect(),
        DecodingResult::F64(v) => v.into_iter().map(|m| to_mm(m * 1000.0)).collect(),
        _ => {
            return Err(invalid(
                "data",
                format!("depth TIFF must hold unsigned 16-bit or float samples ({color:?} has another sample format)"),
            ));
        }
    };
    if data.len() != width as usize * height as usize {
        return Err(invalid("data", format!("TIFF of {width}×{height} decoded to {} samples", data.len())));
    }
    Ok(DepthImage { width, height, data })
}

/// An image message (raw or compressed) as RGB.
pub fn message_to_rgb(msg: &ImageMessageView<'_>) -> R<RgbImage> {
    match msg {
        ImageMessageView::Raw(v) => view_to_rgb(v),
        ImageMessageView::Compressed(v) => compressed_view_to_rgb(v),
    }
}

/// An image message (raw or compressed) as millimetres.
pub fn message_to_depth_mm(msg: &ImageMessageView<'_>, mm_per_unit: f64) -> R<DepthImage> {
    match msg {
        ImageMessageView::Raw(v) => view_to_depth_mm(v, mm_per_unit),
        ImageMessageView::Compressed(v) => compressed_view_to_depth_mm(v, mm_per_unit),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(encoding: &str, w: u32, h: u32, step: u32, data: Vec<u8>) -> Image {
        Image { encoding: encoding.into(), width: w, height: h, step, data, ..Default::default() }
    }

    #[test]
    fn lying_image_sizes_are_errors_not_allocations() {
        let max = u32::MAX;
        for enc in ["16UC1", "mono16", "32FC1", "yuv422"] {
            for (w, h, step) in [(max, max, max), (max / 4, max, max), (1000, 1000, 4000)] {
                let img = raw(enc, w, h, step, vec![0; 120]);
                assert!(image_to_depth_mm(&img, 1.0).is_err(), "{enc} {w}×{h}");
                assert!(image_to_depth_mm(&img, 2.0).is_err(), "{enc} {w}×{h}");
            }
        }
        for enc in ["rgb8", "bgra8", "mono8", "yuv422"] {
            assert!(image_to_rgb(&raw(enc, max, max, max, vec![0; 120])).is_err(), "{enc}");
        }
        let e = image_to_depth_mm(&raw("32FC1", 1000, 1000, 4000, vec![0; 120]), 1.0).unwrap_err();
        assert_eq!(e, DecodeError::Truncated { field: "data", offset: 0, needed: 4_000_000, available: 120 });
    }

    #[test]
    fn colour_encodings() {
        let rgb = image_to_rgb(&raw("rgb8", 2, 1, 6, vec![1, 2, 3, 4, 5, 6])).unwrap();
        assert_eq!(rgb.data, vec![1, 2, 3, 4, 5, 6]);
        let bgr = image_to_rgb(&raw("bgr8", 2, 1, 6, vec![1, 2, 3, 4, 5, 6])).unwrap();
        assert_eq!(bgr.data, vec![3, 2, 1, 6, 5, 4]);
        let mono = image_to_rgb(&raw("mono8", 2, 1, 2, vec![7, 9])).unwrap();
        assert_eq!(mono.data, vec![7, 7, 7, 9, 9, 9]);
        // Padded rows (step 4 for 1 px of rgb8).
        let pad = image_to_rgb(&raw("rgb8", 1, 2, 4, vec![1, 2, 3, 0, 4, 5, 6, 0])).unwrap();
        assert_eq!(pad.data, vec![1, 2, 3, 4, 5, 6]);
        assert!(image_to_rgb(&raw("rgb8", 2, 2, 6, vec![0; 11])).is_err());
        assert!(image_to_rgb(&raw("16UC1", 1, 1, 2, vec![0; 2])).is_err());
    }

    #[test]
    fn depth_encodings() {
        let d = image_to_depth_mm(&raw("16UC1", 2, 1, 4, vec![0x34, 0x12, 1, 0]), 1.0).unwrap();
        assert_eq!(d.data, vec![0x1234, 1]);
        let mut be = raw("16UC1", 1, 1, 2, vec![0x12, 0x34]);
        be.is_bigendian = true;
        assert_eq!(image_to_depth_mm(&be, 1.0).unwrap().data, vec![0x1234]);
        let f: Vec<u8> = [0.25f32, f32::NAN, -1.0, 100.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let d = image_to_depth_mm(&raw("32FC1", 4, 1, 16, f), 1.0).unwrap();
        assert_eq!(d.data, vec![250, 0, 0, 65535]);
        assert!(image_to_depth_mm(&raw("rgb8", 1, 1, 3, vec![0; 3]), 1.0).is_err());
    }

    #[test]
    fn png_round_trips_and_is_deterministic() {
        let rgb = RgbImage { width: 3, height: 2, data: (0..18).map(|v| v * 13).collect() };
        let a = encode_png_rgb(&rgb).unwrap();
        assert_eq!(a, encode_png_rgb(&rgb).unwrap());
        assert_eq!(decode_rgb_file(&a).unwrap(), rgb);
        let depth = DepthImage { width: 2, height: 2, data: vec![0, 1, 1000, 65535] };
        let png = encode_png_depth(&depth).unwrap();
        assert_eq!(decode_depth_file(&png, 1.0).unwrap(), depth);
        let msg = CompressedImage {
            format: "16UC1; compressedDepth png".into(),
            data: [vec![0u8; 12], png].concat(),
            ..Default::default()
        };
        assert_eq!(compressed_to_depth_mm(&msg, 1.0).unwrap(), depth);
        // A colour PNG is not depth.
        assert!(decode_depth_file(&a, 1.0).is_err());
    }

    /// Our PNG bytes are those of `image`'s encoder with the settings the crate always used.
    #[test]
    fn png_bytes_equal_the_image_crates_encoder() {
        use image::ImageEncoder;
        let reference = |data: &[u8], w: u32, h: u32, c: image::ExtendedColorType| {
            let mut out = Vec::new();
            image::codecs::png::PngEncoder::new_with_quality(
                &mut out,
                image::codecs::png::CompressionType::Fast,
                image::codecs::png::FilterType::Adaptive,
            )
            .write_image(data, w, h, c)
            .unwrap();
            out
        };
        let mut seed = 12345u32;
        let mut noise = || {
            seed = seed.wrapping_mul(1_103_515_245).wrapping_add(12345);
            (seed >> 16) as u16
        };
        for (w, h) in [(1, 1), (3, 2), (64, 48), (640, 8)] {
            let n = (w * h) as usize;
            // Half noise, half smooth, as camera frames are.
            let rgb: Vec<u8> = (0..n * 3).map(|i| if i % 2 == 0 { noise() as u8 } else { (i / 7) as u8 }).collect();
            let depth: Vec<u16> = (0..n).map(|i| if i % 3 == 0 { noise() } else { 500 + (i % 40) as u16 }).collect();
            let img = RgbImage { width: w, height: h, data: rgb.clone() };
            assert_eq!(encode_png_rgb(&img).unwrap(), reference(&rgb, w, h, image::ExtendedColorType::Rgb8));
            let native: Vec<u8> = depth.iter().flat_map(|v| v.to_ne_bytes()).collect();
            let want = reference(&native, w, h, image::ExtendedColorType::L16);
            let d = DepthImage { width: w, height: h, data: depth.clone() };
            assert_eq!(encode_png_depth(&d).unwrap(), want);
            // Straight from message bytes, either byte order.
            for be in [false, true] {
                let bytes: Vec<u8> =
                    depth.iter().flat_map(|v| if be { v.to_be_bytes() } else { v.to_le_bytes() }).collect();
                let v = ImageView {
                    stamp_ns: 0,
                    height: h,
                    width: w,
                    encoding: "16UC1",
                    is_bigendian: be,
                    step: w * 2,
                    data: &bytes,
                };
                assert_eq!(encode_png_depth_view(&v, 1.0).unwrap().unwrap(), want);
                assert!(encode_png_depth_view(&v, 2.0).is_none());
            }
            let v = ImageView {
                stamp_ns: 0,
                height: h,
                width: w,
                encoding: "rgb8",
                is_bigendian: false,
                step: w * 3,
                data: &rgb,
            };
            assert_eq!(encode_png_rgb_view(&v).unwrap().unwrap(), encode_png_rgb(&img).unwrap());
        }
    }

    #[test]
    fn jpeg_decodes() {
        use image::ImageEncoder;
        let px: Vec<u8> = std::iter::repeat_n([200u8, 100, 50], 64).flatten().collect();
        let mut jpg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpg, 95)
            .write_image(&px, 8, 8, image::ExtendedColorType::Rgb8)
            .unwrap();
        let img =
            compressed_to_rgb(&CompressedImage { format: "jpeg".into(), data: jpg, ..Default::default() }).unwrap();
        assert_eq!((img.width, img.height), (8, 8));
        assert!(img.data.iter().zip(&px).all(|(a, b)| a.abs_diff(*b) < 8));
    }
}
