//! Focal-stack directories: images plus a `stack.json` sidecar, and depth maps.
//!
//! ```json
//! {"focal_slices": [{"file": "slice_00.png", "diopters": 0.6}, …],
//!  "fov_deg": 20, "pupil_mm": 4, "color_space": "linear" | "srgb",
//!  "depth": {"file": "depth.exr", "unit": "metres" | "diopters", "scale": 0.001},
//!  "all_in_focus": "color.png"}
//! ```
//! `depth` (an all-in-focus depth map) and `all_in_focus` are optional and only the
//! `linear` solver needs them. A 16-bit PNG depth stores `value · scale` in `unit`
//! (default scale 0.001: millimetres or millidiopters); EXR depth is read as is.

use super::error::one_line;
use super::image::{
    read_image, read_image_info, read_image_with_format, srgb_to_linear, ImageInfo,
};
use super::IoError;
use crate::math::Real;
use crate::raster::{Image, Plane};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const SIDECAR: &str = "stack.json";

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ColorSpace {
    Linear,
    Srgb,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum DepthUnit {
    Metres,
    Diopters,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SliceEntry {
    pub file: String,
    pub diopters: Real,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthEntry {
    pub file: String,
    pub unit: DepthUnit,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<Real>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sidecar {
    pub focal_slices: Vec<SliceEntry>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fov_deg: Option<Real>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pupil_mm: Option<Real>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub color_space: Option<ColorSpace>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<DepthEntry>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub all_in_focus: Option<String>,
}

/// A loaded focal stack, slices sorted by diopters, colour in linear light.
#[derive(Clone, Debug)]
pub struct FocalStack {
    pub dir: PathBuf,
    pub sidecar: Sidecar,
    pub diopters: Vec<Real>,
    pub files: Vec<PathBuf>,
    pub slices: Vec<Image>,
    /// Depth in diopters, if the sidecar has one.
    pub depth: Option<Plane>,
    pub all_in_focus: Option<Image>,
}

/// The detail on one line: it can quote the sidecar (a key, a file name), whose JSON
/// escapes can hold line breaks.
fn invalid(path: &Path, detail: impl Into<String>) -> IoError {
    IoError::Invalid {
        path: path.to_path_buf(),
        detail: one_line(&detail.into()),
    }
}

pub fn read_sidecar(dir: &Path) -> Result<Sidecar, IoError> {
    let path = dir.join(SIDECAR);
    if !dir.is_dir() {
        return Err(IoError::NotFound {
            path: dir.to_path_buf(),
        });
    }
    let text = std::fs::read_to_string(&path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => invalid(
            &path,
            "not found (a focal stack directory needs a stack.json sidecar)",
        ),
        _ => IoError::Io {
            path: path.clone(),
            action: "read",
            cause: e,
        },
    })?;
    parse_sidecar(&path, &text)
}

/// Parses the text of a `stack.json` sidecar and checks it (`path` names the file in
/// errors).
pub fn parse_sidecar(path: &Path, text: &str) -> Result<Sidecar, IoError> {
    let sc: Sidecar = serde_json::from_str(text).map_err(|e| invalid(path, e.to_string()))?;
    if sc.focal_slices.is_empty() {
        return Err(invalid(path, "\"focal_slices\" is empty"));
    }
    let most = crate::decompose::geometry::MAX_FOCAL_SLICES;
    if sc.focal_slices.len() > most {
        return Err(invalid(
            path,
            format!(
                "\"focal_slices\" lists {} slices, more than the limit of {most}",
                sc.focal_slices.len()
            ),
        ));
    }
    for (i, s) in sc.focal_slices.iter().enumerate() {
        if !s.diopters.is_finite() {
            return Err(invalid(
                path,
                format!("slice {i} ({}): diopters must be finite", s.file),
            ));
        }
    }
    Ok(sc)
}

/// Convert colour to linear light in place.
pub fn linearise(img: &mut Image, space: ColorSpace) {
    if space == ColorSpace::Srgb {
        super::image::map_image(img, srgb_to_linear);
    }
}

/// Read a depth map and return it in diopters. Refuses NaN/Inf and negative values,
/// naming the file and the first bad pixel.
pub fn read_depth(path: &Path, unit: DepthUnit, png_scale: Real) -> Result<Plane, IoError> {
    let (img, fmt) = read_image_with_format(path)?;
    if img.num_channels() != 1 {
        return Err(IoError::Format {
            path: path.to_path_buf(),
            expected: "a single-channel depth map (EXR or 16-bit PNG)".into(),
            found: fmt.to_string(),
        });
    }
    let is_png = !fmt.float;
    if is_png && fmt.bits != 16 {
        return Err(IoError::Format {
            path: path.to_path_buf(),
            expected: "a 16-bit single-channel PNG depth map".into(),
            found: fmt.to_string(),
        });
    }
    let mut plane = img.channels.into_iter().next().expect("one channel");
    for (k, v) in plane.data.iter_mut().enumerate() {
        let raw = if is_png {
            (*v * 65535.0).round() * png_scale
        } else {
            *v
        };
        let (x, y) = (k % plane.width, k / plane.width);
        if !raw.is_finite() {
            return Err(invalid(
                path,
                format!("depth is not finite at pixel ({x}, {y})"),
            ));
        }
        if raw < 0.0 {
            return Err(invalid(
                path,
                format!("depth is negative ({raw}) at pixel ({x}, {y})"),
            ));
        }
        *v = match unit {
            DepthUnit::Diopters => raw,
            DepthUnit::Metres => {
                if raw == 0.0 {
                    return Err(invalid(
                        path,
                        format!("depth is 0 metres at pixel ({x}, {y}) (infinitely near)"),
                    ));
                }
                1.0 / raw
            }
        };
    }
    Ok(plane)
}

/// What a focal stack directory holds, from its sidecar and its images' headers only.
#[derive(Clone, Debug)]
pub struct StackInfo {
    pub sidecar: Sidecar,
    /// Size and planes of the slices (the first slice's header).
    pub image: ImageInfo,
    /// Images the directory's stack decodes to: slices, all-in-focus, depth.
    pub images: usize,
}

/// `path`, named by `what` in the sidecar `sc_path`, must be a regular file.
fn named_file(sc_path: &Path, dir: &Path, file: &str, what: String) -> Result<PathBuf, IoError> {
    let path = dir.join(file);
    if path.is_file() {
        return Ok(path);
    }
    let problem = match std::fs::metadata(&path) {
        Ok(m) if m.is_dir() => "which is a directory",
        Ok(_) => "which is not a regular file",
        Err(_) => "which does not exist",
    };
    Err(invalid(
        sc_path,
        format!("{what} names {}, {problem}", path.display()),
    ))
}

/// Reads a focal stack directory's sidecar and its images' headers (no pixels): checks that
/// every named file exists and that the slices share one size, so that the work can be
/// sized before anything is decoded.
pub fn stack_info(dir: &Path) -> Result<StackInfo, IoError> {
    let sidecar = read_sidecar(dir)?;
    let sc_path = dir.join(SIDECAR);
    let mut first: Option<(ImageInfo, PathBuf)> = None;
    for e in &sidecar.focal_slices {
        let path = named_file(&sc_path, dir, &e.file, format!("slice at {} D", e.diopters))?;
        let info = read_image_info(&path)?;
        match &first {
            None => first = Some((info, path)),
            Some((f, fpath)) if (f.width, f.height) != (info.width, info.height) => {
                return Err(invalid(
                    &path,
                    format!(
                        "image is {}×{} but {} is {}×{}",
                        info.width,
                        info.height,
                        fpath.display(),
                        f.width,
                        f.height
                    ),
                ))
            }
            Some(_) => {}
        }
    }
    let (image, _) = first.expect("read_sidecar refuses an empty focal_slices");
    if let Some(d) = &sidecar.depth {
        named_file(&sc_path, dir, &d.file, "depth".into())?;
    }
    if let Some(f) = &sidecar.all_in_focus {
        named_file(&sc_path, dir, f, "all_in_focus".into())?;
    }
    let images = sidecar.focal_slices.len()
        + usize::from(sidecar.depth.is_some())
        + usize::from(sidecar.all_in_focus.is_some());
    Ok(StackInfo {
        sidecar,
        image,
        images,
    })
}

/// Read the images of a focal stack directory; all must share one size and channel count.
pub fn read_focal_stack(
    dir: &Path,
    color_space: Option<ColorSpace>,
) -> Result<FocalStack, IoError> {
    read_focal_stack_from(dir, stack_info(dir)?, color_space)
}

/// [`read_focal_stack`] for a directory whose [`stack_info`] the caller already has.
pub fn read_focal_stack_from(
    dir: &Path,
    info: StackInfo,
    color_space: Option<ColorSpace>,
) -> Result<FocalStack, IoError> {
    let sidecar = info.sidecar;
    let sc_path = dir.join(SIDECAR);
    let space = color_space
        .or(sidecar.color_space)
        .unwrap_or(ColorSpace::Linear);
    let mut entries: Vec<&SliceEntry> = sidecar.focal_slices.iter().collect();
    entries.sort_by(|a, b| a.diopters.partial_cmp(&b.diopters).expect("finite"));
    if entries.windows(2).any(|w| w[0].diopters == w[1].diopters) {
        return Err(invalid(&sc_path, "two focal slices have the same diopters"));
    }
    let mut slices = Vec::with_capacity(entries.len());
    let mut files: Vec<PathBuf> = Vec::with_capacity(entries.len());
    for e in &entries {
        let path = dir.join(&e.file);
        let mut img = read_image(&path)?;
        if let Some(first) = slices.first() {
            let first: &Image = first;
            if img.width != first.width
                || img.height != first.height
                || img.num_channels() != first.num_channels()
            {
                return Err(invalid(
                    &path,
                    format!(
                        "image is {}×{} with {} channel(s) but {} is {}×{} with {}",
                        img.width,
                        img.height,
                        img.num_channels(),
                        files[0].display(),
                        first.width,
                        first.height,
                        first.num_channels()
                    ),
                ));
            }
        }
        linearise(&mut img, space);
        slices.push(img);
        files.push(path);
    }
    let (w, h) = (slices[0].width, slices[0].height);
    let depth = match &sidecar.depth {
        None => None,
        Some(d) => {
            let p = dir.join(&d.file);
            let plane = read_depth(&p, d.unit, d.scale.unwrap_or(0.001))?;
            if plane.width != w || plane.height != h {
                return Err(invalid(
                    &p,
                    format!(
                        "depth is {}×{} but the slices are {w}×{h}",
                        plane.width, plane.height
                    ),
                ));
            }
            Some(plane)
        }
    };
    let all_in_focus = match &sidecar.all_in_focus {
        None => None,
        Some(f) => {
            let p = dir.join(f);
            let mut img = read_image(&p)?;
            if img.width != w || img.height != h || img.num_channels() != slices[0].num_channels() {
                return Err(invalid(
                    &p,
                    format!("all-in-focus image does not match the slices ({w}×{h})"),
                ));
            }
            linearise(&mut img, space);
            Some(img)
        }
    };
    Ok(FocalStack {
        dir: dir.to_path_buf(),
        diopters: entries.iter().map(|e| e.diopters).collect(),
        sidecar,
        files,
        slices,
        depth,
        all_in_focus,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_one_line(e: &IoError, path: &Path) {
        let m = e.to_string();
        assert!(m.starts_with(&format!("{}: ", path.display())), "{m}");
        assert!(
            !m.contains(|c: char| c.is_control() || c == '\u{2028}'),
            "{m:?}"
        );
    }

    /// Found by fuzzing (stack_json): an unknown key with an escaped form feed or line
    /// break was quoted into the message as it is.
    #[test]
    fn sidecar_errors_quoting_the_file_stay_on_one_line() {
        let p = Path::new("stack/stack.json");
        for text in [
            r#"{"\fo": 1}"#,
            r#"{"focal_slices": [{"file": "a.png", "diopters": 1, "x\ny": 2}]}"#,
            r#"{"focal_slices": [], "color_space": "s\u2028rgb"}"#,
        ] {
            let e = parse_sidecar(p, text).unwrap_err();
            assert!(matches!(e, IoError::Invalid { .. }), "{e}");
            assert_one_line(&e, p);
        }
        assert!(
            parse_sidecar(p, r#"{"focal_slices": [{"file": "a.png", "diopters": 1}]}"#).is_ok()
        );
    }

    #[test]
    fn a_slice_file_name_with_a_line_break_is_named_on_one_line() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join(SIDECAR),
            r#"{"focal_slices": [{"file": "slice\n00.png", "diopters": 1}]}"#,
        )
        .unwrap();
        let e = read_focal_stack(dir.path(), None).unwrap_err();
        assert_one_line(&e, &dir.path().join(SIDECAR));
        assert!(e.to_string().contains("which does not exist"), "{e}");
    }
}
