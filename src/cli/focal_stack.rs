//! `iterfx focal-stack`: synthesise a focal stack directory (images + stack.json) from
//! RGB + depth with the same thin-lens model as the decomposition, for ground truths.

use super::enums::Format;
use crate::decompose::params::{DEFAULT_FOV_DEG, DEFAULT_PUPIL_MM};
use crate::decompose::synth;
use crate::io::image::{linear_to_srgb, read_image_with_format, write_exr, write_png16};
use crate::io::stack::{
    read_depth, ColorSpace, DepthEntry, DepthUnit, Sidecar, SliceEntry, SIDECAR,
};
use crate::math::Real;
use crate::pipeline::report::write_json;
use crate::pipeline::{usage, FramePattern, FrameRange};
use crate::raster::{Image, Plane};
use anyhow::{Context, Result};
use std::path::PathBuf;

/// Synthesise a focal stack from an all-in-focus image and its depth map.
///
/// Writes slice_NN.png|exr, depth.exr (diopters), color.png|exr and stack.json into
/// --output (or OUTPUT/NNNN/ for patterns), ready for `decompose --focal-stack` and
/// `--ground-truth`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Colour image and depth map (patterns like 'c_{:04}.png' allowed).
    #[arg(long, num_args = 2, value_names = ["COLOR", "DEPTH"], required = true)]
    pub rgbd: Vec<String>,
    /// Focus distances: START:END:COUNT (uniform, inclusive) or a list D1,D2,… in diopters.
    #[arg(long, default_value = "0.6:1.8:23", value_name = "SPEC")]
    pub slices: String,
    /// Output directory (or pattern).
    #[arg(short, long, value_name = "DIR")]
    pub output: String,
    /// Unit of the depth values.
    #[arg(long, value_enum, default_value = "metres")]
    pub depth_unit: DepthUnit,
    /// 16-bit PNG depth: stored value × this = depth in --depth-unit.
    #[arg(long, default_value_t = 0.001)]
    pub depth_scale: Real,
    /// Pupil diameter, millimetres.
    #[arg(long, default_value_t = DEFAULT_PUPIL_MM)]
    pub pupil_mm: Real,
    /// Horizontal field of view, degrees.
    #[arg(long, default_value_t = DEFAULT_FOV_DEG)]
    pub fov_deg: Real,
    /// Colour space of the input colour (and of the written slices) [default: srgb for PNG, linear for EXR].
    #[arg(long, value_enum)]
    pub color_space: Option<ColorSpace>,
    /// Slice image format.
    #[arg(long, value_enum, default_value = "png")]
    pub format: Format,
    /// Depth layers for compositing (distinct depths are used exactly when fewer).
    #[arg(long, default_value_t = 32)]
    pub max_layers: usize,
    /// Frames for patterns: A-B[:S].
    #[arg(long)]
    pub frames: Option<String>,
}

/// Parse `START:END:COUNT` or `D1,D2,…`.
pub fn parse_slices(s: &str) -> Result<Vec<Real>, String> {
    let bad = || format!("--slices {s:?}: expected START:END:COUNT or D1,D2,… (diopters)");
    let v: Vec<Real> = if s.contains(':') {
        let parts: Vec<&str> = s.split(':').collect();
        if parts.len() != 3 {
            return Err(bad());
        }
        let a: Real = parts[0].trim().parse().map_err(|_| bad())?;
        let b: Real = parts[1].trim().parse().map_err(|_| bad())?;
        let n: usize = parts[2].trim().parse().map_err(|_| bad())?;
        if n == 0 || b < a {
            return Err(bad());
        }
        crate::decompose::geometry::uniform_slices(a, b, n)
    } else {
        s.split(',')
            .map(|t| t.trim().parse::<Real>().map_err(|_| bad()))
            .collect::<Result<_, _>>()?
    };
    if v.is_empty() || v.iter().any(|x| !x.is_finite()) {
        return Err(bad());
    }
    Ok(v)
}

pub fn run(a: &Args) -> Result<()> {
    let foci = parse_slices(&a.slices).map_err(usage)?;
    if !(a.pupil_mm.is_finite() && a.pupil_mm > 0.0) {
        return Err(usage(format!("--pupil-mm must be > 0, got {}", a.pupil_mm)));
    }
    if a.max_layers == 0 || a.max_layers > 1024 {
        return Err(usage(format!(
            "--max-layers must be in 1..=1024, got {}",
            a.max_layers
        )));
    }
    if !(a.fov_deg > 0.0 && a.fov_deg < 180.0) {
        return Err(usage(format!(
            "--fov-deg must be in (0, 180), got {}",
            a.fov_deg
        )));
    }
    let cp = FramePattern::parse(&a.rgbd[0]).map_err(usage)?;
    let dp = FramePattern::parse(&a.rgbd[1]).map_err(usage)?;
    let op = FramePattern::parse(&a.output).map_err(usage)?;
    let seq = cp.is_sequence() || dp.is_sequence();
    let frames = match (&a.frames, seq) {
        (Some(f), _) => FrameRange::parse(f).map_err(usage)?.frames(),
        (None, false) => vec![0],
        (None, true) => {
            return Err(usage(
                "--frames A-B is required when an input is a frame pattern",
            ))
        }
    };
    let seq = seq || frames.len() > 1;
    let ext = match a.format {
        Format::Png => "png",
        Format::Exr => "exr",
    };
    for frame in frames {
        let dir: PathBuf = if op.is_sequence() {
            op.path(frame)
        } else if seq {
            op.path(0).join(format!("{frame:04}"))
        } else {
            op.path(0)
        };
        let (cpath, dpath) = (cp.path(frame), dp.path(frame));
        let ctx = || format!("frame {frame}");
        let (mut img, fmt) = read_image_with_format(&cpath).with_context(ctx)?;
        let space = a.color_space.unwrap_or(if fmt.float {
            ColorSpace::Linear
        } else {
            ColorSpace::Srgb
        });
        crate::io::stack::linearise(&mut img, space);
        let depth = read_depth(&dpath, a.depth_unit, a.depth_scale).with_context(ctx)?;
        if depth.width != img.width || depth.height != img.height {
            return Err(anyhow::anyhow!(
                "{}: depth is {}×{} but the colour image is {}×{}",
                dpath.display(),
                depth.width,
                depth.height,
                img.width,
                img.height
            )
            .context(ctx()));
        }
        let pitch = 2.0 * (0.5 * a.fov_deg.to_radians()).tan() / img.width as Real;
        let stack = synth::focal_stack(
            &img.channels,
            &depth,
            a.pupil_mm * 1e-3,
            pitch,
            &foci,
            a.max_layers,
        );
        let encode = |planes: &[Plane]| {
            let mut im = Image::from_planes(planes.to_vec());
            if a.format == Format::Png && space == ColorSpace::Srgb {
                crate::io::image::map_image(&mut im, |v| linear_to_srgb(v.clamp(0.0, 1.0)));
            }
            im
        };
        let write = |name: &str, im: &Image| -> Result<()> {
            let path = dir.join(name);
            match a.format {
                Format::Png => write_png16(&path, im)?,
                Format::Exr => write_exr(&path, im)?,
            }
            Ok(())
        };
        let mut entries = Vec::new();
        for (j, (f, planes)) in foci.iter().zip(&stack).enumerate() {
            let name = format!("slice_{j:02}.{ext}");
            write(&name, &encode(planes)).with_context(ctx)?;
            entries.push(SliceEntry {
                file: name,
                diopters: *f,
            });
        }
        write(&format!("color.{ext}"), &encode(&img.channels)).with_context(ctx)?;
        write_exr(&dir.join("depth.exr"), &Image::gray(depth.clone())).with_context(ctx)?;
        let sc = Sidecar {
            focal_slices: entries,
            fov_deg: Some(a.fov_deg),
            pupil_mm: Some(a.pupil_mm),
            color_space: Some(if a.format == Format::Exr {
                ColorSpace::Linear
            } else {
                space
            }),
            depth: Some(DepthEntry {
                file: "depth.exr".into(),
                unit: DepthUnit::Diopters,
                scale: None,
            }),
            all_in_focus: Some(format!("color.{ext}")),
        };
        write_json(&dir.join(SIDECAR), &sc).with_context(ctx)?;
        log::info!(
            "focal-stack: frame {frame}: {} slices in {}",
            foci.len(),
            dir.display()
        );
    }
    Ok(())
}
