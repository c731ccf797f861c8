//! `iterfx focal-stack`: synthesise a focal stack directory (images + stack.json) from
//! RGB + depth with the same thin-lens model as the decomposition, for ground truths.

use super::enums::Format;
use super::run_flags::{RunFields, RunFlags};
use crate::decompose::geometry::MAX_FOCAL_SLICES;
use crate::decompose::params::{DEFAULT_FOV_DEG, DEFAULT_PUPIL_MM};
use crate::decompose::synth;
use crate::io::image::{linear_to_srgb, read_image_with_format, write_exr, write_png16};
use crate::io::stack::{
    read_depth, ColorSpace, DepthEntry, DepthUnit, Sidecar, SliceEntry, SIDECAR,
};
use crate::math::Real;
use crate::pipeline::report::write_json;
use crate::pipeline::{usage, FrameContext, FramePattern, FrameRange, Stepped, Stepping};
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
    #[arg(
        long,
        default_value = "0.6:1.8:23",
        value_name = "SPEC",
        allow_hyphen_values = true
    )]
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
    /// Frames, resume, report (the frame loop's flags; frames are independent here).
    #[command(flatten)]
    pub run: RunFlags,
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
        if n > MAX_FOCAL_SLICES {
            return Err(format!(
                "--slices {s:?}: {n} slices is more than the limit of {MAX_FOCAL_SLICES}"
            ));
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
    if v.len() > MAX_FOCAL_SLICES {
        return Err(format!(
            "--slices lists {} slices, more than the limit of {MAX_FOCAL_SLICES}",
            v.len()
        ));
    }
    Ok(v)
}

pub fn run(a: &Args) -> Result<()> {
    let foci = parse_slices(&a.slices).map_err(usage)?;
    if !(a.pupil_mm.is_finite() && a.pupil_mm > 0.0) {
        return Err(usage(format!("--pupil-mm must be > 0, got {}", a.pupil_mm)));
    }
    if !(a.depth_scale.is_finite() && a.depth_scale > 0.0) {
        return Err(usage(format!(
            "--depth-scale must be > 0, got {}",
            a.depth_scale
        )));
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
    let pattern = cp.is_sequence() || dp.is_sequence();
    let r = &a.run;
    if r.start_from.is_some() || r.simulate_prefix || r.sequence_start.is_some() {
        return Err(usage(
            "--start-from/--simulate-prefix/--sequence-start: focal-stack frames are independent",
        ));
    }
    let fields = RunFields {
        frames: r.frames.clone(),
        skip_missing: r.skip_missing,
        resume: r.resume,
        report: r.report.clone(),
        ..RunFields::default()
    };
    let default_frames = (!pattern).then(|| FrameRange::parse("0").expect("static"));
    let run_dir = op.root_dir();
    let mut cfg = fields.config(default_frames, &run_dir, None)?;
    if !pattern {
        cfg.single_input = Some(("--rgbd".into(), a.rgbd[0].clone()));
    }
    let seq = pattern || cfg.frames.frames().len() > 1;
    let out_dir = move |frame: i64| -> PathBuf {
        if op.is_sequence() {
            op.path(frame)
        } else if seq {
            op.path(0).join(format!("{frame:04}"))
        } else {
            op.path(0)
        }
    };
    let reader = Reader {
        color: cp,
        depth: dp,
        a,
    };
    let job = Job {
        a,
        foci,
        out_dir: Box::new(out_dir.clone()),
    };
    let writer = Writer {
        out_dir: Box::new(out_dir),
    };
    let bar = super::progress::Bar::new();
    crate::pipeline::run(&cfg, "focal-stack", &reader, job, writer, &bar)?;
    Ok(())
}

/// Reads a frame's colour image (linearised) and depth map.
struct Reader<'a> {
    color: FramePattern,
    depth: FramePattern,
    a: &'a Args,
}

struct Input {
    img: Image,
    depth: Plane,
    space: ColorSpace,
}

impl crate::pipeline::Read for Reader<'_> {
    type Input = Input;

    fn read(&self, frame: i64) -> Result<Input> {
        let a = self.a;
        let (cpath, dpath) = (self.color.path(frame), self.depth.path(frame));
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
        Ok(Input { img, depth, space })
    }

    fn identity(&self, frame: i64) -> Result<serde_json::Value> {
        let mut v = Vec::new();
        for p in [self.color.path(frame), self.depth.path(frame)] {
            let (size, hash) = crate::io::hash::hash_file(&p)
                .map_err(|e| anyhow::Error::new(e).context(format!("frame {frame}")))?;
            v.push(serde_json::json!([size, format!("{hash:016x}")]));
        }
        Ok(serde_json::json!({ "files": v }))
    }

    fn sequence_start(&self) -> Option<i64> {
        None
    }
}

/// Synthesises one frame's stack (thin-lens defocus by layered compositing).
struct Job<'a> {
    a: &'a Args,
    foci: Vec<Real>,
    out_dir: Box<dyn Fn(i64) -> PathBuf + 'a>,
}

/// A frame's images (encoded) and its stack.json.
struct Output {
    dir: PathBuf,
    images: Vec<(String, Image, Format)>,
    sidecar: Sidecar,
}

impl crate::pipeline::Job for Job<'_> {
    type Input = Input;
    type Output = Output;

    fn kind(&self) -> &'static str {
        "focal-stack"
    }
    fn params(&self) -> serde_json::Value {
        let a = self.a;
        serde_json::json!({
            "slices": self.foci, "depth_unit": a.depth_unit, "depth_scale": a.depth_scale,
            "pupil_mm": a.pupil_mm, "fov_deg": a.fov_deg, "color_space": a.color_space,
            "format": a.format, "max_layers": a.max_layers,
        })
    }
    fn stepping(&self) -> Stepping {
        Stepping::Stateless
    }

    fn step(&mut self, ctx: FrameContext, x: Input) -> Result<Stepped<Output>> {
        let (a, frame) = (self.a, ctx.frame);
        let Input { img, depth, space } = x;
        let foci = &self.foci;
        let pitch = 2.0 * (0.5 * a.fov_deg.to_radians()).tan() / img.width as Real;
        let stack = synth::focal_stack(
            &img.channels,
            &depth,
            a.pupil_mm * 1e-3,
            pitch,
            foci,
            a.max_layers,
        );
        let ext = match a.format {
            Format::Png => "png",
            Format::Exr => "exr",
        };
        let encode = |planes: &[Plane]| {
            let mut im = Image::from_planes(planes.to_vec());
            if a.format == Format::Png && space == ColorSpace::Srgb {
                crate::io::image::map_image(&mut im, |v| linear_to_srgb(v.clamp(0.0, 1.0)));
            }
            im
        };
        let mut images = Vec::new();
        let mut entries = Vec::new();
        for (j, (f, planes)) in foci.iter().zip(&stack).enumerate() {
            let name = format!("slice_{j:02}.{ext}");
            images.push((name.clone(), encode(planes), a.format));
            entries.push(SliceEntry {
                file: name,
                diopters: *f,
            });
        }
        images.push((format!("color.{ext}"), encode(&img.channels), a.format));
        images.push(("depth.exr".into(), Image::gray(depth), Format::Exr));
        let sidecar = Sidecar {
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
        Ok(Stepped {
            output: Some(Output {
                dir: (self.out_dir)(frame),
                images,
                sidecar,
            }),
            entry: serde_json::json!({"slices": foci.len(), "size": [img.width, img.height]}),
            warnings: Vec::new(),
        })
    }
}

/// Writes a frame's slices, colour, depth and stack.json.
struct Writer<'a> {
    out_dir: Box<dyn Fn(i64) -> PathBuf + Send + 'a>,
}

impl crate::pipeline::Write for Writer<'_> {
    type Output = Output;

    fn write(&mut self, frame: i64, o: Output) -> Result<Vec<PathBuf>> {
        let ctx = || format!("frame {frame}");
        let mut files = Vec::new();
        for (name, im, format) in &o.images {
            let path = o.dir.join(name);
            match format {
                Format::Png => write_png16(&path, im).with_context(ctx)?,
                Format::Exr => write_exr(&path, im).with_context(ctx)?,
            }
            files.push(path);
        }
        let sc = o.dir.join(SIDECAR);
        write_json(&sc, &o.sidecar).with_context(ctx)?;
        files.push(sc);
        log::info!(
            "focal-stack: frame {frame}: {} slices in {}",
            o.sidecar.focal_slices.len(),
            o.dir.display()
        );
        Ok(files)
    }
    fn frame_dir(&self, frame: i64) -> PathBuf {
        (self.out_dir)(frame)
    }
    fn is_output_of(&self, name: &str, _frame: i64) -> bool {
        name == SIDECAR
            || name.starts_with("slice_")
            || name.starts_with("color.")
            || name == "depth.exr"
    }
}
