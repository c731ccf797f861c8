//! PNG and EXR images in and out, and the sRGB transfer curve.
//!
//! # What is read
//! - **PNG** (`.png`, any case): 8- or 16-bit gray, gray+alpha, RGB or RGBA; palette and
//!   1/2/4-bit images are expanded to 8 bits. Alpha is dropped, so the image has 1 (gray) or
//!   3 (RGB) channels, with samples `value / 255` or `value / 65535` in `[0, 1]`. No gamma or
//!   colour-profile handling: the stored code values are returned as they are.
//! - **EXR** (`.exr`, any case): the first non-deep layer at its largest resolution level.
//!   Channels `R`, `G`, `B` give 3 planes (others such as `A` or `Z` are ignored); otherwise a
//!   layer with a single channel of any name (`Y`, `Z`, `depth`, …), or one channel plus `A`,
//!   gives 1 plane. Samples (f16, f32 or u32) are converted to `Real` without scaling; the data
//!   window's origin is ignored. Subsampled channels are refused.
//!
//! Headers claiming more than [`MAX_PIXELS`] pixels, or zero width or height, are refused
//! before pixel memory is allocated.
//!
//! # What is written
//! [`write_png16`] / [`write_png8`]: 1 channel as gray, 3 as RGB, samples clamped to `[0, 1]`
//! (NaN as 0) and rounded to the nearest level. [`write_exr`]: 32-bit float, ZIP-compressed
//! scan lines, 1 channel named `Y` or 3 named `R`, `G`, `B`. All writes are atomic.

use std::fmt;
use std::fs::File;
use std::io::{BufReader, Cursor, Seek, SeekFrom};
use std::path::Path;

use ::image::codecs::png::{PngDecoder, PngEncoder};
use ::image::{ColorType, ExtendedColorType, ImageDecoder, ImageEncoder, ImageError, Limits};
use rayon::prelude::*;

use super::atomic::write_atomic_bytes;
use super::error::{one_line, IoError};
use super::guard::no_panic;
use crate::math::Real;
use crate::raster::{Image, Plane};

/// Largest accepted image, in pixels (width × height), checked against the file's header.
pub const MAX_PIXELS: u64 = 1 << 28;

/// Memory the PNG decoder may use for metadata chunks (text, ICC profile, …).
const PNG_METADATA_LIMIT: u64 = 64 << 20;

/// The most a compressed stream expands: DEFLATE (PNG, EXR's ZIP, PXR24 and DWA) stays
/// below 1032:1 (a 258-byte match costs at least 2 bits); EXR's RLE (64:1), PIZ and B44 stay
/// below it too. A header that claims more samples than its file could expand to is refused
/// before the decoder allocates them.
const MAX_EXPANSION: u64 = 1032;

/// Decoded bytes allowed beyond `MAX_EXPANSION × file size` (tiny images, headers).
const EXPANSION_SLACK: u64 = 1 << 16;

/// What an image's header says: enough to size the work before decoding it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageInfo {
    pub width: usize,
    pub height: usize,
    /// Planes [`read_image`] returns: 1 (gray, single-channel) or 3 (RGB).
    pub planes: usize,
}

/// How the samples of a file read by [`read_image_with_format`] were stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SourceFormat {
    /// Bits per sample: 8 or 16 for PNG; 16 or 32 for EXR.
    pub bits: u8,
    /// Floating-point samples (EXR f16/f32).
    pub float: bool,
    /// `"gray"`, `"gray+alpha"`, `"RGB"`, `"RGBA"` (PNG, EXR), `"single-channel"` or
    /// `"single-channel+alpha"` (EXR).
    pub layout: &'static str,
}

impl fmt::Display for SourceFormat {
    /// E.g. `8-bit RGB`, `16-bit gray`, `32-bit float single-channel`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let float = if self.float { " float" } else { "" };
        write!(f, "{}-bit{float} {}", self.bits, self.layout)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Png,
    Exr,
}

fn kind_of(path: &Path) -> Result<Kind, IoError> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_default();
    if ext.eq_ignore_ascii_case("png") {
        Ok(Kind::Png)
    } else if ext.eq_ignore_ascii_case("exr") {
        Ok(Kind::Exr)
    } else {
        Err(IoError::UnsupportedExtension {
            path: path.to_path_buf(),
            ext,
        })
    }
}

/// Reads a PNG or EXR image, chosen by extension (see the module docs for what is read).
pub fn read_image(path: &Path) -> Result<Image, IoError> {
    read_image_with_format(path).map(|(img, _)| img)
}

/// [`read_image`], also saying how the file stored its samples, so that a caller can insist
/// on, e.g., a 16-bit single-channel PNG with [`IoError::Format`].
pub fn read_image_with_format(path: &Path) -> Result<(Image, SourceFormat), IoError> {
    match kind_of(path)? {
        Kind::Png => read_png(path),
        Kind::Exr => read_exr(path),
    }
}

/// Reads only the header of a PNG or EXR image: its size and the planes [`read_image`]
/// would return, with the same refusals (size limits, samples the file cannot hold). Reads
/// a few KB whatever the header claims.
pub fn read_image_info(path: &Path) -> Result<ImageInfo, IoError> {
    match kind_of(path)? {
        Kind::Png => {
            let h = png_header(path)?;
            Ok(ImageInfo {
                width: h.width as usize,
                height: h.height as usize,
                planes: h.keep,
            })
        }
        Kind::Exr => {
            let meta = exr_meta(path)?;
            let header = meta
                .headers
                .iter()
                .find(|h| !h.deep)
                .expect("exr_meta refuses files without a flat layer");
            let names: Vec<String> = header
                .channels
                .list
                .iter()
                .map(|c| c.name.to_string())
                .collect();
            let rgb = ["R", "G", "B"].iter().all(|c| names.iter().any(|n| n == c));
            Ok(ImageInfo {
                width: header.layer_size.width(),
                height: header.layer_size.height(),
                planes: if rgb { 3 } else { 1 },
            })
        }
    }
}

/// Refuses a header whose samples (`decoded` bytes) exceed what `file_bytes` of compressed
/// (`expansion` = [`MAX_EXPANSION`]) or raw (`expansion` = 1) data can hold.
fn check_decodable(
    path: &Path,
    format: &'static str,
    what: &str,
    decoded: u64,
    file_bytes: u64,
    expansion: u64,
) -> Result<(), IoError> {
    let most = file_bytes
        .saturating_mul(expansion)
        .saturating_add(EXPANSION_SLACK);
    if decoded > most {
        return Err(IoError::corrupt(
            path,
            format,
            format!(
                "{what} needs {decoded} bytes of samples, more than a {file_bytes}-byte file can hold (at most {most})"
            ),
        ));
    }
    Ok(())
}

fn file_size(path: &Path, file: &File) -> Result<u64, IoError> {
    file.metadata()
        .map(|m| m.len())
        .map_err(|e| IoError::read(path, "read", e))
}

/// Validates claimed dimensions; returns the pixel count.
fn check_size(path: &Path, width: u64, height: u64) -> Result<usize, IoError> {
    if width == 0 || height == 0 {
        return Err(IoError::Empty {
            path: path.to_path_buf(),
            width,
            height,
        });
    }
    let too_large = || IoError::TooLarge {
        path: path.to_path_buf(),
        width,
        height,
        limit: MAX_PIXELS,
    };
    let pixels = width
        .checked_mul(height)
        .filter(|&p| p <= MAX_PIXELS)
        .ok_or_else(too_large)?;
    usize::try_from(pixels).map_err(|_| too_large())
}

fn alloc<T: Clone>(path: &Path, len: usize, fill: Option<T>) -> Result<Vec<T>, IoError> {
    let mut v = Vec::new();
    v.try_reserve_exact(len).map_err(|_| IoError::OutOfMemory {
        path: path.to_path_buf(),
        bytes: (len as u64).saturating_mul(std::mem::size_of::<T>() as u64),
    })?;
    if let Some(x) = fill {
        v.resize(len, x);
    }
    Ok(v)
}

fn png_error(path: &Path, e: ImageError) -> IoError {
    match e {
        ImageError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            IoError::corrupt(path, "PNG", "unexpected end of file")
        }
        ImageError::IoError(io) => IoError::read(path, "read", io),
        ImageError::Limits(l) => IoError::DecoderLimit {
            path: path.to_path_buf(),
            format: "PNG",
            detail: one_line(&l),
        },
        ImageError::Unsupported(u) => IoError::Unsupported {
            path: path.to_path_buf(),
            format: "PNG",
            detail: one_line(&u),
        },
        other => IoError::corrupt(path, "PNG", other),
    }
}

/// A PNG decoder past the header, with what the header says.
struct PngHeader {
    decoder: PngDecoder<BufReader<File>>,
    width: u32,
    height: u32,
    /// Pixels.
    n: usize,
    /// Samples per pixel, 16-bit samples, planes kept, layout.
    stride: usize,
    wide: bool,
    keep: usize,
    layout: &'static str,
    /// Decoded bytes.
    total: usize,
}

fn png_header(path: &Path) -> Result<PngHeader, IoError> {
    let file = File::open(path).map_err(|e| IoError::read(path, "open", e))?;
    let file_bytes = file_size(path, &file)?;
    let mut limits = Limits::default();
    limits.max_alloc = Some(PNG_METADATA_LIMIT);
    let decoder = no_panic(path, "PNG", "decoder", || {
        PngDecoder::with_limits(BufReader::new(file), limits)
    })?
    .map_err(|e| png_error(path, e))?;

    let (w, h) = decoder.dimensions();
    let n = check_size(path, w.into(), h.into())?;
    let (stride, wide, keep, layout) = match decoder.color_type() {
        ColorType::L8 => (1, false, 1, "gray"),
        ColorType::La8 => (2, false, 1, "gray+alpha"),
        ColorType::Rgb8 => (3, false, 3, "RGB"),
        ColorType::Rgba8 => (4, false, 3, "RGBA"),
        ColorType::L16 => (1, true, 1, "gray"),
        ColorType::La16 => (2, true, 1, "gray+alpha"),
        ColorType::Rgb16 => (3, true, 3, "RGB"),
        ColorType::Rgba16 => (4, true, 3, "RGBA"),
        other => {
            return Err(IoError::Unsupported {
                path: path.to_path_buf(),
                format: "PNG",
                detail: format!("color type {other:?}"),
            })
        }
    };
    let bytes_per_pixel = stride * if wide { 2 } else { 1 };
    let total = decoder.total_bytes();
    if total != n as u64 * bytes_per_pixel as u64 {
        return Err(IoError::corrupt(path, "PNG", "inconsistent image size"));
    }
    // The inflated stream holds the stored rows (palette and 1/2/4-bit samples before their
    // expansion to 8 bits) and one filter byte per row.
    let bits = u64::from(decoder.original_color_type().bits_per_pixel());
    let inflated = (u64::from(w) * bits).div_ceil(8).saturating_add(1) * u64::from(h);
    check_decodable(
        path,
        "PNG",
        &format!("{w}×{h} {layout}"),
        inflated,
        file_bytes,
        MAX_EXPANSION,
    )?;
    let total = usize::try_from(total).map_err(|_| IoError::OutOfMemory {
        path: path.to_path_buf(),
        bytes: total,
    })?;
    Ok(PngHeader {
        decoder,
        width: w,
        height: h,
        n,
        stride,
        wide,
        keep,
        layout,
        total,
    })
}

fn read_png(path: &Path) -> Result<(Image, SourceFormat), IoError> {
    let PngHeader {
        decoder,
        width: w,
        height: h,
        n,
        stride,
        wide,
        keep,
        layout,
        total,
    } = png_header(path)?;
    let bytes_per_pixel = stride * if wide { 2 } else { 1 };
    let mut buf = alloc(path, total, Some(0u8))?;
    no_panic(path, "PNG", "decoder", || decoder.read_image(&mut buf))?
        .map_err(|e| png_error(path, e))?;

    let mut planes = Vec::with_capacity(keep);
    for c in 0..keep {
        let mut data = alloc::<Real>(path, n, None)?;
        let pixels = buf.chunks_exact(bytes_per_pixel);
        if wide {
            data.extend(
                pixels.map(|p| Real::from(u16::from_ne_bytes([p[2 * c], p[2 * c + 1]])) / 65535.0),
            );
        } else {
            data.extend(pixels.map(|p| Real::from(p[c]) / 255.0));
        }
        planes.push(Plane {
            width: w as usize,
            height: h as usize,
            data,
        });
    }
    let format = SourceFormat {
        bits: if wide { 16 } else { 8 },
        float: false,
        layout,
    };
    Ok((Image::from_planes(planes), format))
}

fn exr_error(path: &Path, e: exr::error::Error) -> IoError {
    use exr::error::Error as E;
    match e {
        E::Io(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            IoError::corrupt(path, "EXR", "unexpected end of file")
        }
        E::Io(io) => IoError::read(path, "read", io),
        E::Invalid(m) => IoError::corrupt(path, "EXR", m),
        E::NotSupported(m) => IoError::Unsupported {
            path: path.to_path_buf(),
            format: "EXR",
            detail: one_line(&m),
        },
        E::Aborted => IoError::corrupt(path, "EXR", "reading aborted"),
    }
}

/// The headers of an EXR file, checked (see [`exr_meta_from`]).
fn exr_meta(path: &Path) -> Result<exr::meta::MetaData, IoError> {
    let file = File::open(path).map_err(|e| IoError::read(path, "open", e))?;
    let file_bytes = file_size(path, &file)?;
    exr_meta_from(path, &mut BufReader::new(file), file_bytes)
}

/// Reads the headers and refuses, before the decoder allocates anything they size: layers
/// above [`MAX_PIXELS`] or empty; an offset table longer than the file; sample buffers or a
/// block larger than the file's bytes could decompress to; files with only deep layers.
fn exr_meta_from(
    path: &Path,
    reader: &mut BufReader<File>,
    file_bytes: u64,
) -> Result<exr::meta::MetaData, IoError> {
    use exr::compression::Compression;
    let meta = no_panic(path, "EXR", "decoder", || {
        exr::meta::MetaData::read_from_buffered(reader, false)
    })?
    .map_err(|e| exr_error(path, e))?;
    let mut table = 0u64;
    for header in meta.headers.iter() {
        let (w, h) = (header.layer_size.width(), header.layer_size.height());
        check_size(path, w as u64, h as u64)?;
        if !header.deep {
            let expansion = match header.compression {
                Compression::Uncompressed => 1,
                _ => MAX_EXPANSION,
            };
            let what = format!("a {w}×{h} layer of {} channels", header.channels.list.len());
            let pixels = no_panic(path, "EXR", "decoder", || header.total_pixel_bytes())?;
            check_decodable(path, "EXR", &what, pixels as u64, file_bytes, expansion)?;
            // The decoder reserves up to a block's size per chunk read (a tile may be larger
            // than its layer, so this is not implied by the check above).
            let block = no_panic(path, "EXR", "decoder", || header.max_block_byte_size())?;
            check_decodable(
                path,
                "EXR",
                "one block",
                block as u64,
                file_bytes,
                MAX_EXPANSION,
            )?;
        }
        table = table.saturating_add((header.chunk_count as u64).saturating_mul(8));
        if table > file_bytes {
            return Err(IoError::corrupt(
                path,
                "EXR",
                format!(
                    "the offset tables list {} chunks, more than a {file_bytes}-byte file holds",
                    table / 8
                ),
            ));
        }
    }
    if !meta.headers.iter().any(|h| !h.deep) {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            format: "EXR",
            detail: "only deep-data layers".into(),
        });
    }
    Ok(meta)
}

fn read_exr(path: &Path) -> Result<(Image, SourceFormat), IoError> {
    use exr::prelude::traits::*;
    use exr::prelude::{f16, FlatSamples};

    let file = File::open(path).map_err(|e| IoError::read(path, "open", e))?;
    let file_bytes = file_size(path, &file)?;
    let mut reader = BufReader::new(file);
    exr_meta_from(path, &mut reader, file_bytes)?;
    reader
        .seek(SeekFrom::Start(0))
        .map_err(|e| IoError::read(path, "read", e))?;

    let exr_image = no_panic(path, "EXR", "decoder", || {
        read()
            .no_deep_data()
            .largest_resolution_level()
            .all_channels()
            .first_valid_layer()
            .all_attributes()
            .from_buffered(reader)
    })?
    .map_err(|e| exr_error(path, e))?;

    let layer = exr_image.layer_data;
    let (w, h) = (layer.size.width(), layer.size.height());
    let n = check_size(path, w as u64, h as u64)?;
    let channels = &layer.channel_data.list;
    let names: Vec<String> = channels.iter().map(|c| c.name.to_string()).collect();
    let find = |name: &str| names.iter().position(|x| x == name);

    let (picked, layout) = match (find("R"), find("G"), find("B")) {
        (Some(r), Some(g), Some(b)) => (
            vec![r, g, b],
            if find("A").is_some() { "RGBA" } else { "RGB" },
        ),
        _ if channels.len() == 1 => (vec![0], "single-channel"),
        _ => {
            let non_alpha: Vec<usize> = (0..names.len()).filter(|&i| names[i] != "A").collect();
            if non_alpha.len() == 1 && names.len() == 2 {
                (non_alpha, "single-channel+alpha")
            } else {
                return Err(IoError::Format {
                    path: path.to_path_buf(),
                    expected: "an EXR layer with R, G, B channels or a single channel".into(),
                    found: format!("channels {}", one_line(&names.join(", "))),
                });
            }
        }
    };

    let mut planes = Vec::with_capacity(picked.len());
    let (mut bits, mut float) = (0u8, false);
    for &i in &picked {
        let ch = &channels[i];
        if ch.sampling.x() != 1 || ch.sampling.y() != 1 {
            return Err(IoError::Unsupported {
                path: path.to_path_buf(),
                format: "EXR",
                detail: format!(
                    "channel {} is subsampled {}×{}",
                    one_line(&names[i]),
                    ch.sampling.x(),
                    ch.sampling.y()
                ),
            });
        }
        if ch.sample_data.len() != n {
            return Err(IoError::corrupt(
                path,
                "EXR",
                format!(
                    "channel {} has {} samples, expected {n}",
                    names[i],
                    ch.sample_data.len()
                ),
            ));
        }
        let mut data = alloc::<Real>(path, n, None)?;
        match &ch.sample_data {
            FlatSamples::F16(v) => {
                data.extend(v.iter().map(|&x| f16::to_f64(x)));
                bits = bits.max(16);
                float = true;
            }
            FlatSamples::F32(v) => {
                data.extend(v.iter().map(|&x| Real::from(x)));
                bits = 32;
                float = true;
            }
            FlatSamples::U32(v) => {
                data.extend(v.iter().map(|&x| Real::from(x)));
                bits = 32;
            }
        }
        planes.push(Plane {
            width: w,
            height: h,
            data,
        });
    }
    Ok((
        Image::from_planes(planes),
        SourceFormat {
            bits,
            float,
            layout,
        },
    ))
}

/// Checks that `img` is a consistent 1- or 3-channel, non-empty image; returns its
/// dimensions as `u32`.
fn check_writable(path: &Path, img: &Image, format: &str) -> Result<(u32, u32), IoError> {
    let unwritable = |reason: String| IoError::Unwritable {
        path: path.to_path_buf(),
        reason,
    };
    let nc = img.channels.len();
    if nc != 1 && nc != 3 {
        return Err(unwritable(format!(
            "{format} output needs 1 or 3 channels, image has {nc}"
        )));
    }
    if img.width == 0 || img.height == 0 {
        return Err(IoError::Empty {
            path: path.to_path_buf(),
            width: img.width as u64,
            height: img.height as u64,
        });
    }
    for (i, p) in img.channels.iter().enumerate() {
        if p.width != img.width || p.height != img.height || p.data.len() != img.width * img.height
        {
            return Err(unwritable(format!(
                "channel {i} is {}×{} with {} samples, image is {}×{}",
                p.width,
                p.height,
                p.data.len(),
                img.width,
                img.height
            )));
        }
    }
    // PNG allows at most 2^31 - 1 per dimension; EXR stores i32 coordinates.
    const MAX_SIDE: usize = i32::MAX as usize;
    if img.width > MAX_SIDE || img.height > MAX_SIDE {
        return Err(unwritable(format!(
            "{}×{} is too large",
            img.width, img.height
        )));
    }
    Ok((img.width as u32, img.height as u32))
}

/// `v` clamped to `[0, 1]` (NaN as 0) on `levels` + 1 levels, rounded to nearest (halves
/// up, as `round`). Written with a truncating cast: `x − ⌊x⌋` is exact for 0 ≤ x < 2³², and
/// `round` is a library call per sample on the baseline x86-64 target.
#[inline]
fn quantize(v: Real, levels: Real) -> Real {
    // Branch-free: NaN maps to 0, the rest clamps to [0, levels] and rounds half up
    // (the fraction compared with 0.5, not `x + 0.5` truncated, which rounds up the
    // largest double below one half).
    let x = if v.is_nan() {
        0.0
    } else {
        v.clamp(0.0, 1.0) * levels
    };
    let t = x as u32 as Real;
    t + ((x - t >= 0.5) as u8 as Real)
}

fn encode_png(
    path: &Path,
    bytes: &[u8],
    w: u32,
    h: u32,
    color: ExtendedColorType,
) -> Result<(), IoError> {
    let mut out = Vec::new();
    PngEncoder::new(&mut out)
        .write_image(bytes, w, h, color)
        .map_err(|e| IoError::Encode {
            path: path.to_path_buf(),
            format: "PNG",
            detail: one_line(&e),
        })?;
    write_atomic_bytes(path, &out)
}

/// Writes a 16-bit PNG: 1 channel as gray, 3 as RGB; samples clamped to `[0, 1]` and
/// rounded to the nearest of 65536 levels (`k / 65535` is restored exactly by [`read_image`]).
pub fn write_png16(path: &Path, img: &Image) -> Result<(), IoError> {
    let (w, h) = check_writable(path, img, "PNG")?;
    let n = img.width * img.height;
    let mut bytes = Vec::with_capacity(n * img.channels.len() * 2);
    for i in 0..n {
        for p in &img.channels {
            bytes.extend_from_slice(&(quantize(p.data[i], 65535.0) as u16).to_ne_bytes());
        }
    }
    let color = if img.channels.len() == 1 {
        ExtendedColorType::L16
    } else {
        ExtendedColorType::Rgb16
    };
    encode_png(path, &bytes, w, h, color)
}

/// Writes an 8-bit PNG (previews, pictures for the docs); like [`write_png16`] with 256 levels.
pub fn write_png8(path: &Path, img: &Image) -> Result<(), IoError> {
    let (w, h) = check_writable(path, img, "PNG")?;
    let c = img.channels.len();
    let mut bytes = vec![0u8; img.width * img.height * c];
    // Pixel by pixel (contiguous writes, one pass over the output).
    for (i, px) in bytes.chunks_exact_mut(c).enumerate() {
        for (b, p) in px.iter_mut().zip(&img.channels) {
            *b = quantize(p.data[i], 255.0) as u8;
        }
    }
    let color = if c == 1 {
        ExtendedColorType::L8
    } else {
        ExtendedColorType::Rgb8
    };
    encode_png(path, &bytes, w, h, color)
}

/// Writes a 32-bit float EXR (ZIP-compressed scan lines): 1 channel named `Y`, or 3 named
/// `R`, `G`, `B`. Samples are rounded to `f32`, NaN and infinities kept.
pub fn write_exr(path: &Path, img: &Image) -> Result<(), IoError> {
    use exr::prelude::{
        AnyChannel, AnyChannels, Encoding, FlatSamples, LayerAttributes, SmallVec, WritableImage,
    };

    let _ = check_writable(path, img, "EXR")?;
    let names: &[&str] = if img.channels.len() == 1 {
        &["Y"]
    } else {
        &["R", "G", "B"]
    };
    let list: SmallVec<[AnyChannel<FlatSamples>; 4]> = names
        .iter()
        .zip(&img.channels)
        .map(|(&name, p)| {
            let samples = p.data.iter().map(|&v| v as f32).collect();
            AnyChannel::new(name, FlatSamples::F32(samples))
        })
        .collect();
    let layer = exr::prelude::Layer::new(
        (img.width, img.height),
        LayerAttributes::default(),
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(list),
    );
    let mut buf = Cursor::new(Vec::new());
    exr::prelude::Image::from_layer(layer)
        .write()
        .to_buffered(&mut buf)
        .map_err(|e| IoError::Encode {
            path: path.to_path_buf(),
            format: "EXR",
            detail: one_line(&e),
        })?;
    write_atomic_bytes(path, buf.get_ref())
}

/// sRGB-encoded value to linear light (IEC 61966-2-1): `s / 12.92` up to `0.04045`, else
/// `((s + 0.055) / 1.055)^2.4`.
pub fn srgb_to_linear(v: Real) -> Real {
    if v <= SRGB_KNEE {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear light to sRGB-encoded value, the inverse of [`srgb_to_linear`]: `12.92 l` up to
/// `0.04045 / 12.92`, else `1.055 l^(1/2.4) - 0.055`, but at least `0.04045`.
///
/// The standard's two segments do not quite meet: decoding jumps up by ~2.3e-9 at `0.04045`,
/// and the standard's encoder (knee `0.0031308`) dips by ~3e-8 there. Here the knee is the
/// decoder's `0.04045` mapped through the linear segment (`≈0.00313080495`), and the linear
/// values inside the decoder's jump (`0.00313080495..0.00313080728`, which have no sRGB
/// preimage) encode to `0.04045`. So this curve is continuous and non-decreasing,
/// `linear_to_srgb(srgb_to_linear(s)) == s` to rounding for every `s`, and
/// `srgb_to_linear(linear_to_srgb(l)) == l` outside that 2.3e-9 band; it differs from the
/// standard's encoder by at most ~1e-7, only for `l` in `0.0031308..0.00313080728`.
pub fn linear_to_srgb(v: Real) -> Real {
    if v <= SRGB_KNEE / 12.92 {
        v * 12.92
    } else {
        (1.055 * v.powf(1.0 / 2.4) - 0.055).max(SRGB_KNEE)
    }
}

const SRGB_KNEE: Real = 0.04045;

/// Applies `f` to every sample of every channel (in parallel; element-wise, so the result
/// does not depend on the thread count).
pub fn map_image(img: &mut Image, f: fn(Real) -> Real) {
    for p in &mut img.channels {
        p.data
            .par_chunks_mut(crate::math::REDUCE_CHUNK)
            .for_each(|chunk| {
                for v in chunk {
                    *v = f(*v);
                }
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::SplitMix64;
    use std::fs;

    /// The cast-based rounding is `round` on every sample it sees: exact halves, the
    /// neighbours of halves one ulp either side, the ends, and a dense sweep; NaN is 0.
    #[test]
    fn quantize_rounds_like_round() {
        for levels in [255.0, 65535.0] {
            let mut xs: Vec<Real> = (0..=200_000).map(|i| i as Real / 200_000.0).collect();
            for k in 0..levels as u32 {
                let half = (k as Real + 0.5) / levels;
                xs.extend([half, half.next_up(), half.next_down()]);
            }
            xs.extend([-1.0, 0.0, 1.0, 2.0, Real::INFINITY, Real::NEG_INFINITY]);
            for &x in &xs {
                let want = (x.clamp(0.0, 1.0) * levels).round();
                assert_eq!(quantize(x, levels), want, "{x} on {levels}");
            }
        }
        assert_eq!(quantize(Real::NAN, 255.0), 0.0);
    }

    fn test_image(w: usize, h: usize, nc: usize, levels: u64, seed: u64) -> Image {
        let mut rng = SplitMix64::new(seed);
        let planes = (0..nc)
            .map(|_| {
                let data = (0..w * h)
                    .map(|_| (rng.next_u64() % (levels + 1)) as Real / levels as Real)
                    .collect();
                Plane {
                    width: w,
                    height: h,
                    data,
                }
            })
            .collect();
        Image::from_planes(planes)
    }

    #[test]
    fn png16_round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        for nc in [1, 3] {
            let mut img = test_image(37, 23, nc, 65535, nc as u64);
            // Make sure the extremes are present.
            img.channels[0].data[0] = 0.0;
            img.channels[0].data[1] = 1.0;
            img.channels[0].data[2] = 1.0 / 65535.0;
            let p = dir.path().join(format!("img{nc}.png"));
            write_png16(&p, &img).unwrap();
            let (back, fmt) = read_image_with_format(&p).unwrap();
            assert_eq!(back, img);
            let layout = if nc == 1 { "gray" } else { "RGB" };
            assert_eq!(
                fmt,
                SourceFormat {
                    bits: 16,
                    float: false,
                    layout
                }
            );
        }
    }

    #[test]
    fn png8_round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        for nc in [1, 3] {
            let img = test_image(19, 31, nc, 255, 10 + nc as u64);
            let p = dir.path().join(format!("prev{nc}.PNG"));
            write_png8(&p, &img).unwrap();
            let (back, fmt) = read_image_with_format(&p).unwrap();
            assert_eq!(back, img);
            assert_eq!(fmt.bits, 8);
            assert_eq!(
                fmt.to_string(),
                if nc == 1 { "8-bit gray" } else { "8-bit RGB" }
            );
        }
    }

    #[test]
    fn png_write_clamps_and_rounds() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.png");
        let data = vec![-1.0, 2.0, Real::NAN, 0.5, 0.4 / 65535.0, 0.6 / 65535.0];
        let img = Image::gray(Plane {
            width: 3,
            height: 2,
            data,
        });
        write_png16(&p, &img).unwrap();
        let back = read_image(&p).unwrap();
        let want = [0.0, 1.0, 0.0, 32768.0 / 65535.0, 0.0, 1.0 / 65535.0];
        assert_eq!(back.channels[0].data, want);
    }

    #[test]
    fn png_alpha_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rgba.png");
        // 2×1 RGBA8 and 1×2 LA16 written directly through the image crate.
        let mut out = Vec::new();
        PngEncoder::new(&mut out)
            .write_image(
                &[10, 20, 30, 40, 50, 60, 70, 80],
                2,
                1,
                ExtendedColorType::Rgba8,
            )
            .unwrap();
        fs::write(&p, &out).unwrap();
        let (img, fmt) = read_image_with_format(&p).unwrap();
        assert_eq!(fmt.layout, "RGBA");
        assert_eq!(img.channels.len(), 3);
        assert_eq!(img.channels[2].data, vec![30.0 / 255.0, 70.0 / 255.0]);

        let q = dir.path().join("la.png");
        let mut out = Vec::new();
        let la: Vec<u8> = [1000u16, 7, 65535, 9]
            .iter()
            .flat_map(|v| v.to_ne_bytes())
            .collect();
        PngEncoder::new(&mut out)
            .write_image(&la, 1, 2, ExtendedColorType::La16)
            .unwrap();
        fs::write(&q, &out).unwrap();
        let (img, fmt) = read_image_with_format(&q).unwrap();
        assert_eq!(fmt.to_string(), "16-bit gray+alpha");
        assert_eq!(
            img.channels,
            vec![Plane {
                width: 1,
                height: 2,
                data: vec![1000.0 / 65535.0, 1.0]
            }]
        );
    }

    #[test]
    fn exr_round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        for nc in [1, 3] {
            let (w, h) = (41, 17);
            let planes = (0..nc)
                .map(|c| {
                    Plane::from_fn(w, h, |x, y| {
                        let v = ((x * 7 + y * 13 + c) as f32 * 0.37).sin() * 1e3;
                        Real::from(v)
                    })
                })
                .collect();
            let mut img = Image::from_planes(planes);
            img.channels[0].data[0] = -0.0;
            img.channels[0].data[1] = Real::from(1e-30f32);
            img.channels[0].data[2] = Real::from(f32::MAX);
            let p = dir.path().join(format!("d{nc}.exr"));
            write_exr(&p, &img).unwrap();
            let (back, fmt) = read_image_with_format(&p).unwrap();
            assert!(
                back == img,
                "EXR round trip with {nc} channels is not exact"
            );
            assert_eq!(fmt.bits, 32);
            assert!(fmt.float);

            // Channel names as documented.
            let raw = exr::prelude::read_first_flat_layer_from_file(&p).unwrap();
            let names: Vec<String> = raw
                .layer_data
                .channel_data
                .list
                .iter()
                .map(|c| c.name.to_string())
                .collect();
            let want: Vec<&str> = if nc == 1 {
                vec!["Y"]
            } else {
                vec!["B", "G", "R"]
            };
            assert_eq!(names, want);
        }
    }

    #[test]
    fn exr_single_channel_of_any_name_and_f16() {
        use exr::prelude::{
            f16, AnyChannel, AnyChannels, Encoding, FlatSamples, LayerAttributes, SmallVec,
            WritableImage,
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("depth.EXR");
        let vals: Vec<f16> = (0..6).map(|i| f16::from_f32(i as f32 * 0.25)).collect();
        let list: SmallVec<[AnyChannel<FlatSamples>; 4]> =
            SmallVec::from_vec(vec![AnyChannel::new("depth", FlatSamples::F16(vals))]);
        let layer = exr::prelude::Layer::new(
            (3, 2),
            LayerAttributes::default(),
            Encoding::UNCOMPRESSED,
            AnyChannels::sort(list),
        );
        exr::prelude::Image::from_layer(layer)
            .write()
            .to_file(&p)
            .unwrap();
        let (img, fmt) = read_image_with_format(&p).unwrap();
        assert_eq!(fmt.to_string(), "16-bit float single-channel");
        assert_eq!(img.channels[0].data, vec![0.0, 0.25, 0.5, 0.75, 1.0, 1.25]);
        assert_eq!((img.width, img.height), (3, 2));
    }

    #[test]
    fn srgb_curve() {
        assert_eq!(srgb_to_linear(0.0), 0.0);
        assert_eq!(srgb_to_linear(1.0), 1.0);
        assert!((linear_to_srgb(1.0) - 1.0).abs() < 1e-15);
        assert!((srgb_to_linear(0.5) - 0.214_041_140_482_232_5).abs() < 1e-12);
        assert!((linear_to_srgb(0.0031308) - 0.04045).abs() < 1e-7);
        assert!((srgb_to_linear(0.04045) - 0.04045 / 12.92).abs() < 1e-15);
        for k in 0..=100_000 {
            let s = k as Real / 100_000.0;
            assert!(
                (linear_to_srgb(srgb_to_linear(s)) - s).abs() < 1e-12,
                "s = {s}"
            );
            let l = s; // grid avoids the ~2e-9 gap above the linear knee
            assert!(
                (srgb_to_linear(linear_to_srgb(l)) - l).abs() < 1e-12,
                "l = {l}"
            );
        }
        // Continuous and non-decreasing across the knee, in both directions.
        let (s0, l0) = (SRGB_KNEE, SRGB_KNEE / 12.92);
        for i in 0..=2000 {
            let (s, l) = (
                s0 + (i as Real - 1000.0) * 1e-11,
                l0 + (i as Real - 1000.0) * 1e-11,
            );
            assert!(srgb_to_linear(s) <= srgb_to_linear(s + 1e-11), "s = {s}");
            assert!(linear_to_srgb(l) <= linear_to_srgb(l + 1e-11), "l = {l}");
            assert!(
                (linear_to_srgb(l + 1e-11) - linear_to_srgb(l)) < 1e-9,
                "l = {l}"
            );
            assert!(
                (linear_to_srgb(srgb_to_linear(s)) - s).abs() < 1e-12,
                "s = {s}"
            );
            assert!(
                (srgb_to_linear(linear_to_srgb(l)) - l).abs() < 3e-9,
                "l = {l}"
            );
        }
    }

    #[test]
    fn map_image_applies_to_all_channels() {
        let mut img = test_image(100, 50, 3, 255, 3);
        let orig = img.clone();
        map_image(&mut img, srgb_to_linear);
        map_image(&mut img, linear_to_srgb);
        for (a, b) in img.channels.iter().zip(&orig.channels) {
            for (x, y) in a.data.iter().zip(&b.data) {
                assert!((x - y).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn truncated_png_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good.png");
        write_png16(&good, &test_image(64, 64, 3, 65535, 7)).unwrap();
        let bytes = fs::read(&good).unwrap();
        assert!(
            bytes.len() > 20_000,
            "noise should not compress: {}",
            bytes.len()
        );
        let p = dir.path().join("slice_03.png");
        // Every cut that removes part of the image data (the last 12 bytes are IEND).
        let cuts = [
            0,
            1,
            7,
            8,
            16,
            29,
            33,
            40,
            100,
            bytes.len() / 2,
            bytes.len() - 20,
        ];
        for cut in cuts {
            fs::write(&p, &bytes[..cut]).unwrap();
            let e = read_image(&p).unwrap_err();
            let m = e.to_string();
            assert!(m.starts_with(&p.display().to_string()), "{m}");
            assert!(m.contains("slice_03.png") && !m.contains('\n'), "{m}");
            assert!(matches!(e, IoError::Corrupt { .. }), "cut {cut}: {m}");
        }
    }

    #[test]
    fn corrupt_bytes_never_panic() {
        let dir = tempfile::tempdir().unwrap();
        let src_png = dir.path().join("src.png");
        let src_exr = dir.path().join("src.exr");
        write_png8(&src_png, &test_image(16, 16, 3, 255, 1)).unwrap();
        write_exr(&src_exr, &test_image(16, 16, 3, 1000, 2)).unwrap();
        let mut rng = SplitMix64::new(99);
        for (src, name) in [(&src_png, "bad.png"), (&src_exr, "bad.exr")] {
            let bytes = fs::read(src).unwrap();
            let p = dir.path().join(name);
            for round in 0..300 {
                let mut b = bytes.clone();
                for _ in 0..1 + round % 4 {
                    let i = rng.below(b.len());
                    b[i] ^= 1 << rng.below(8);
                }
                if round % 3 == 0 {
                    b.truncate(rng.below(b.len()));
                }
                fs::write(&p, &b).unwrap();
                if let Err(e) = read_image(&p) {
                    let m = e.to_string();
                    assert!(m.contains(name) && !m.contains('\n'), "{m}");
                }
            }
        }
    }

    #[test]
    fn garbage_and_missing_files() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("noise.png");
        fs::write(&p, b"this is not a png at all, just some text bytes").unwrap();
        let m = read_image(&p).unwrap_err().to_string();
        assert!(m.contains("noise.png") && m.contains("corrupt PNG"), "{m}");

        let q = dir.path().join("noise.exr");
        fs::write(&q, [0u8; 3]).unwrap();
        let m = read_image(&q).unwrap_err().to_string();
        assert!(m.contains("noise.exr"), "{m}");

        let missing = dir.path().join("depth.exr");
        let e = read_image(&missing).unwrap_err();
        assert!(matches!(e, IoError::NotFound { .. }));
        assert_eq!(e.to_string(), format!("{}: not found", missing.display()));

        let t = dir.path().join("frame.tiff");
        let m = read_image(&t).unwrap_err().to_string();
        assert!(m.contains("frame.tiff") && m.contains("\".tiff\""), "{m}");
        let m = read_image(&dir.path().join("noext"))
            .unwrap_err()
            .to_string();
        assert!(m.contains("(none)"), "{m}");
    }

    fn crc32(bytes: &[u8]) -> u32 {
        let mut c = !0u32;
        for &b in bytes {
            c ^= u32::from(b);
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }

    fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let start = out.len();
        out.extend_from_slice(kind);
        out.extend_from_slice(data);
        let crc = crc32(&out[start..]);
        out.extend_from_slice(&crc.to_be_bytes());
    }

    /// The bytes of a small EXR written by `write_exr` with its dataWindow set to
    /// `side`² (the header then claims samples its bytes do not hold).
    fn exr_claiming(side: i32, nc: usize) -> Vec<u8> {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("small.exr");
        write_exr(&p, &test_image(4, 4, nc, 10, 0)).unwrap();
        let mut b = fs::read(&p).unwrap();
        // dataWindow is a box2i: xmin, ymin, xmax, ymax (i32 little endian).
        let key = b"dataWindow\0box2i\0";
        let at = b.windows(key.len()).position(|w| w == key).unwrap() + key.len() + 4;
        b[at + 8..at + 12].copy_from_slice(&(side - 1).to_le_bytes());
        b[at + 12..at + 16].copy_from_slice(&(side - 1).to_le_bytes());
        b
    }

    /// A PNG whose IHDR says `side`² with `ihdr_tail` (bit depth, colour type, …) and one
    /// empty zlib IDAT.
    fn png_claiming(side: u32, ihdr_tail: [u8; 5]) -> Vec<u8> {
        let mut b = b"\x89PNG\r\n\x1a\n".to_vec();
        let mut ihdr = Vec::new();
        ihdr.extend_from_slice(&side.to_be_bytes());
        ihdr.extend_from_slice(&side.to_be_bytes());
        ihdr.extend_from_slice(&ihdr_tail);
        chunk(&mut b, b"IHDR", &ihdr);
        chunk(
            &mut b,
            b"IDAT",
            &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
        );
        chunk(&mut b, b"IEND", &[]);
        b
    }

    #[test]
    fn huge_png_header_is_refused_before_allocation() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("huge.png");
        fs::write(&p, png_claiming(100_000, [16, 2, 0, 0, 0])).unwrap(); // 16-bit RGB
        let e = read_image(&p).unwrap_err();
        assert!(
            matches!(
                e,
                IoError::TooLarge {
                    width: 100_000,
                    height: 100_000,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("huge.png"), "{e}");
    }

    #[test]
    fn huge_exr_header_is_refused_before_allocation() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("huge.exr");
        fs::write(&p, exr_claiming(100_000, 1)).unwrap();
        let e = read_image(&p).unwrap_err();
        assert!(
            matches!(
                e,
                IoError::TooLarge {
                    width: 100_000,
                    height: 100_000,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn a_header_claiming_more_samples_than_its_file_can_hold_is_refused() {
        // Within MAX_PIXELS, but 16384² samples cannot come out of a few hundred bytes.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("claims.exr");
        fs::write(&p, exr_claiming(16384, 3)).unwrap();
        for e in [
            read_image(&p).unwrap_err(),
            read_image_info(&p).unwrap_err(),
        ] {
            let m = e.to_string();
            assert!(matches!(e, IoError::Corrupt { .. }), "{m}");
            assert!(
                m.contains("claims.exr") && m.contains("16384×16384") && !m.contains('\n'),
                "{m}"
            );
        }

        let q = dir.path().join("claims.png");
        fs::write(&q, png_claiming(16384, [8, 0, 0, 0, 0])).unwrap(); // 8-bit gray
        let e = read_image_info(&q).unwrap_err();
        assert!(matches!(e, IoError::Corrupt { .. }), "{e}");
        assert!(e.to_string().contains("claims.png"), "{e}");
    }

    #[test]
    fn maximally_compressed_images_are_within_the_bound() {
        // Constant images are as compressible as images get; they must still be read.
        let dir = tempfile::tempdir().unwrap();
        let flat = |nc| {
            Image::from_planes(
                (0..nc)
                    .map(|_| Plane {
                        width: 2048,
                        height: 2048,
                        data: vec![0.0; 2048 * 2048],
                    })
                    .collect(),
            )
        };
        for (name, nc) in [("flat.png", 1), ("flat.exr", 3)] {
            let p = dir.path().join(name);
            let img = flat(nc);
            if name.ends_with("png") {
                write_png8(&p, &img).unwrap();
            } else {
                write_exr(&p, &img).unwrap();
            }
            let info = read_image_info(&p).unwrap();
            assert_eq!((info.width, info.height, info.planes), (2048, 2048, nc));
            assert_eq!(read_image(&p).unwrap(), img, "{name}");
        }
    }

    #[test]
    fn unwritable_images_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.png");
        let empty = Image::from_planes(vec![Plane::zeros(0, 0)]);
        assert!(matches!(
            write_png16(&p, &empty),
            Err(IoError::Empty { .. })
        ));
        let two = test_image(2, 2, 2, 255, 0);
        assert!(matches!(
            write_png8(&p, &two),
            Err(IoError::Unwritable { .. })
        ));
        assert!(matches!(
            write_exr(&dir.path().join("x.exr"), &two),
            Err(IoError::Unwritable { .. })
        ));
        let mut bad = test_image(2, 2, 3, 255, 0);
        bad.channels[1].data.pop();
        assert!(matches!(
            write_png16(&p, &bad),
            Err(IoError::Unwritable { .. })
        ));
        assert!(fs::read_dir(dir.path()).unwrap().next().is_none());
    }
}
