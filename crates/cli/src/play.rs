//! `dppo play`: one episode of a checkpoint's deterministic policy on a chosen tile with a chosen
//! command, written as a trajectory CSV, two PNG charts (velocity against the command; foot
//! contacts against the gait's expected stance) and a GIF rendered by MuJoCo.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use dppo_locomotion::env::Probe;
use dppo_locomotion::eval::{self, eval_env_config};
use dppo_locomotion::render::{CameraConfig, FrameRenderer};
use dppo_locomotion::{LocomotionEnv, TRACKING_ERROR_NAMES};
use dppo_metrics::plot::{Series, line_chart};
use dppo_metrics::video::GifWriter;
use dppo_terrain::{Curriculum, CurriculumConfig};
use dppo_vecenv::{EpisodeEnd, EpisodeInfo, VecEnv};

use crate::policy::{load_policy, resolve_checkpoint, run_config};
use crate::{CommonArgs, runtime};

/// Border of the terrain `play` builds (m).
const PLAY_BORDER_M: f64 = 3.0;

/// Options of `dppo play`.
#[derive(Args)]
pub struct PlayArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// A checkpoint (`model_N`, or any of its files), a run folder (its newest checkpoint), or
    /// `teacher` / `teacher-robust` / `student`: the built-in ones.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The tile, `TYPE:LEVEL` (e.g. `stairs_up:6`).
    #[arg(long, default_value = "flat:0")]
    pub terrain: String,
    /// The command `VX,VY,YAW` (m/s, m/s, rad/s), held for the whole episode.
    #[arg(long, default_value = "0.5,0,0", allow_hyphen_values = true)]
    pub command: String,
    /// Output folder.
    #[arg(long, default_value = "runs/play")]
    pub out: PathBuf,
    /// Episode length (s); default: the run's.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Multiplies the observation and scan noise of the run's config (0: clean).
    #[arg(long, default_value_t = 1.0)]
    pub noise_scale: f64,
    /// Video frame width (pixels).
    #[arg(long, default_value_t = 640)]
    pub width: usize,
    /// Video frame height (pixels).
    #[arg(long, default_value_t = 360)]
    pub height: usize,
    /// Video frames per second (a frame every `round(policy rate / fps)` steps).
    #[arg(long, default_value_t = 25.0)]
    pub fps: f64,
    /// Write the trajectory and charts only.
    #[arg(long)]
    pub no_video: bool,
    /// Play under a perturbation of the robustness suite, `NAME=VALUE` (e.g.
    /// `push_sideways=1.0`: a push at 5 s; docs/EVALUATION.md).
    #[arg(long = "perturb", value_name = "NAME=VALUE")]
    pub perturb: Option<String>,
    /// The video's format: `gif` (no encoder needed) or `mp4` (H.264 through `ffmpeg`, which
    /// must be on the PATH).
    #[arg(long, value_enum, default_value_t = VideoFormat::Gif)]
    pub format: VideoFormat,
    /// When `still.png` is taken (s into the episode); default: halfway.
    #[arg(long, value_name = "SECONDS")]
    pub still_at: Option<f64>,
}

/// `--format`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum VideoFormat {
    /// An animated GIF.
    Gif,
    /// An H.264 MP4 (needs `ffmpeg`).
    Mp4,
}

/// The video being written.
enum Video {
    Gif(GifWriter),
    Mp4(dppo_metrics::video::Mp4Writer),
}

impl Video {
    fn push_rgb(&mut self, rgb: &[u8]) -> Result<()> {
        match self {
            Video::Gif(g) => g.push_rgb(rgb)?,
            Video::Mp4(m) => m.push_rgb(rgb)?,
        }
        Ok(())
    }

    fn frames(&self) -> usize {
        match self {
            Video::Gif(g) => g.frames(),
            Video::Mp4(m) => m.frames(),
        }
    }

    fn finish(self) -> Result<()> {
        match self {
            Video::Gif(g) => g.finish()?,
            Video::Mp4(m) => m.finish()?,
        }
        Ok(())
    }
}

pub fn run(args: &PlayArgs) -> Result<()> {
    runtime::check_mujoco()?;
    dppo_nn::memory::keep_freed_memory();
    runtime::init_threads(args.common.threads)?;
    let stem = resolve_checkpoint(&args.checkpoint)?;
    let mut cfg = run_config(&args.common, &stem)?;
    if let Some(s) = args.seconds {
        if !(s > 0.0 && s.is_finite()) {
            bail!("--seconds must be > 0 (got {s})");
        }
        cfg.env.episode_length_s = s;
    }
    let robot = runtime::robot(&cfg)?;
    let (terrain, level) = parse_tile(&args.terrain)?;
    let command = parse_command(&args.command)?;
    let runner = load_policy(&cfg, &robot, &stem)?;

    if !cfg.terrain.types.contains(&terrain) {
        bail!(
            "--terrain {}: the run's terrain has no `{}` tiles",
            args.terrain,
            eval::type_name(terrain)
        );
    }
    // Software OpenGL draws every heightfield cell of every frame: keep only the chosen type's
    // column and a narrow border (a 25 m border costs 6× the frame time), and face the robot
    // along +x, the long axis through the levels.
    cfg.terrain.types = vec![terrain];
    cfg.terrain.columns_per_type = 1;
    cfg.terrain.border = cfg.terrain.border.min(PLAY_BORDER_M);
    let column = 0;
    if level >= cfg.terrain.num_levels {
        bail!(
            "--terrain {}: level {level} does not exist (levels 0–{})",
            args.terrain,
            cfg.terrain.num_levels - 1
        );
    }
    let mut env_cfg = eval_env_config(&cfg.env, 1, args.noise_scale);
    if let Some(p) = &args.perturb {
        let perturbation = dppo_locomotion::perturbation::Perturbation::parse(p)
            .map_err(|e| anyhow::anyhow!("--perturb {p}: {e}"))?;
        perturbation
            .apply(&mut env_cfg)
            .map_err(|e| anyhow::anyhow!("--perturb {p}: {e}"))?;
    }
    let curriculum_cfg = CurriculumConfig {
        enabled: false,
        max_init_level: 0,
        ..CurriculumConfig::default()
    };
    let mut env = LocomotionEnv::new(env_cfg, &cfg.terrain, &curriculum_cfg, &robot, cfg.seed)?;
    env.set_curriculum(Curriculum::fixed(&cfg.terrain, &[(level, column)])?)?;
    env.envs_mut()[0].pin_command(Some(command));
    env.envs_mut()[0].pin_heading(Some(0.0));
    env.restart(cfg.seed);

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let step_dt = env.spec().step_dt;
    let every = ((1.0 / step_dt) / args.fps).round().max(1.0) as usize;
    let mut video = if args.no_video {
        None
    } else {
        let model = env.envs()[0].data().model();
        let renderer = FrameRenderer::new(
            model,
            env.world().index.base_body,
            args.width,
            args.height,
            CameraConfig::default(),
        )?;
        let fps = 1.0 / (every as f64 * step_dt);
        let gif = match args.format {
            VideoFormat::Gif => Video::Gif(GifWriter::create(
                &args.out.join("video.gif"),
                args.width,
                args.height,
                fps,
            )?),
            VideoFormat::Mp4 => Video::Mp4(dppo_metrics::video::Mp4Writer::create(
                &args.out.join("video.mp4"),
                args.width,
                args.height,
                fps,
            )?),
        };
        Some((renderer, gif))
    };

    let mut probes = vec![env.envs()[0].probe(env.world())];
    let mut actions = vec![0.0f32; env.spec().action_dim];
    let mut end: Option<EpisodeInfo> = None;
    // The still is the frame halfway through the episode, or at `--still-at` (the last one if
    // the episode ends sooner).
    let still_step = match args.still_at {
        Some(t) if t >= 0.0 && t.is_finite() => (t / env.spec().step_dt).round() as usize,
        Some(t) => bail!("--still-at {t}: must be a time ≥ 0 in seconds"),
        None => env.spec().max_episode_steps / 2,
    };
    let mut still: Option<Vec<u8>> = None;
    for step in 0..=env.spec().max_episode_steps {
        if let Some((renderer, gif)) = video.as_mut()
            && step % every == 0
        {
            let rgb = renderer.render(env.envs_mut()[0].data_mut())?;
            if step <= still_step {
                still = Some(rgb.to_vec());
            }
            gif.push_rgb(rgb)?;
        }
        runner.act_deterministic(env.observations(), &mut actions)?;
        let out = env.step(&actions);
        if let Some(ep) = out.episodes.first() {
            end = Some(ep.clone());
            break;
        }
        probes.push(env.envs()[0].probe(env.world()));
    }
    let frames = match video {
        Some((_, gif)) => {
            let n = gif.frames();
            gif.finish()?;
            n
        }
        None => 0,
    };
    if let Some(rgb) = &still {
        dppo_metrics::video::write_png_rgb(
            &args.out.join("still.png"),
            args.width,
            args.height,
            rgb,
        )?;
    }
    let feet: Vec<String> = robot.config.feet.iter().map(|f| f.body.clone()).collect();
    let threshold = cfg.env.rewards.contact_threshold;
    let joints: Vec<String> = robot.config.joints.iter().map(|j| j.name.clone()).collect();
    write_csv(
        &args.out.join("trajectory.csv"),
        &probes,
        &feet,
        &cfg.env.termination.penalise_only,
        &joints,
        threshold,
        step_dt,
    )?;
    charts(&args.out, &probes, &feet, threshold, step_dt)?;

    let end = end.context("the episode did not end within its time limit")?;
    let extra = |k: &str| {
        end.extras
            .iter()
            .find(|(n, _)| n == k)
            .map_or(f64::NAN, |(_, v)| *v)
    };
    let [ex, ey, eyaw] = TRACKING_ERROR_NAMES.map(extra);
    let how = match end.end {
        EpisodeEnd::TimeOut => "time-out",
        EpisodeEnd::Terminated => "fall",
        EpisodeEnd::Unstable => "unstable simulation",
    };
    println!(
        "play {} on {}:{level}, command ({:.2}, {:.2}, {:.2}): {:.1} s, ended by {how}, distance {:.2} m, tracking error vx {:.3} vy {:.3} yaw {:.3}; wrote {} (trajectory.csv, velocity.png, contacts.png{})",
        stem.display(),
        eval::type_name(terrain),
        command[0],
        command[1],
        command[2],
        end.length as f64 * step_dt,
        extra("distance_m"),
        ex,
        ey,
        eyaw,
        args.out.display(),
        if frames > 0 {
            format!(
                ", video.{} of {frames} frames, still.png",
                match args.format {
                    VideoFormat::Gif => "gif",
                    VideoFormat::Mp4 => "mp4",
                }
            )
        } else {
            String::new()
        }
    );
    Ok(())
}

fn parse_tile(s: &str) -> Result<(dppo_terrain::TerrainType, usize)> {
    let Some((name, level)) = s.split_once(':') else {
        bail!("--terrain {s}: expected TYPE:LEVEL, e.g. stairs_up:6");
    };
    let t = eval::parse_type(name).with_context(|| {
        format!(
            "--terrain {s}: unknown terrain type `{name}` (one of: {})",
            dppo_terrain::TerrainType::ALL
                .map(eval::type_name)
                .join(", ")
        )
    })?;
    let level = level
        .parse()
        .with_context(|| format!("--terrain {s}: level `{level}` is not a number"))?;
    Ok((t, level))
}

/// A command `VX,VY,YAW` from its text; anything else is an error naming the text.
pub fn parse_command(s: &str) -> Result<[f64; 3]> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .with_context(|| format!("--command {s}: expected three numbers VX,VY,YAW"))?;
    match v.as_slice() {
        &[x, y, w] if v.iter().all(|c| c.is_finite()) => Ok([x, y, w]),
        _ => bail!("--command {s}: expected three finite numbers VX,VY,YAW"),
    }
}

fn write_csv(
    path: &std::path::Path,
    probes: &[Probe],
    feet: &[String],
    excused: &[String],
    joints: &[String],
    threshold: f64,
    dt: f64,
) -> Result<()> {
    let mut text = String::from(
        "t,x,y,z,roll,pitch,yaw,vx,vy,wz,cmd_vx,cmd_vy,cmd_wz,phase,phase_rate,distance",
    );
    for f in feet {
        text.push_str(&format!(
            ",{f}_force_bw,{f}_contact,{f}_expected_stance,{f}_x,{f}_y,{f}_z,{f}_clearance,{f}_riser_ahead"
        ));
    }
    text.push_str(",excused_touch");
    for b in excused {
        text.push_str(&format!(",{b}_touch"));
    }
    for j in joints {
        text.push_str(&format!(",q_{j},target_{j}"));
    }
    text.push('\n');
    for (i, p) in probes.iter().enumerate() {
        let mut row = vec![i as f64 * dt];
        row.extend(p.pos);
        row.extend(p.rpy);
        row.extend(p.velocity);
        row.extend(p.command);
        row.extend([p.phase, p.phase_rate, p.distance]);
        for (f, (force, stance)) in p.foot_force.iter().zip(&p.expected_stance).enumerate() {
            row.extend([*force, f64::from(u8::from(*force > threshold)), *stance]);
            row.extend(p.foot_pos[f]);
            row.extend([p.foot_clearance[f], p.foot_riser_ahead[f]]);
        }
        row.push(f64::from(u8::from(p.excused_touch)));
        row.extend(p.excused_touching.iter().map(|&t| f64::from(u8::from(t))));
        for (q, t) in p.q.iter().zip(&p.target) {
            row.extend([*q, *t]);
        }
        let cells: Vec<String> = row.iter().map(|v| format!("{v:.5}")).collect();
        text.push_str(&cells.join(","));
        text.push('\n');
    }
    let mut f =
        std::fs::File::create(path).with_context(|| format!("cannot write {}", path.display()))?;
    f.write_all(text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

fn charts(
    out: &std::path::Path,
    probes: &[Probe],
    feet: &[String],
    threshold: f64,
    dt: f64,
) -> Result<()> {
    let t = |i: usize| i as f64 * dt;
    let column = |f: &dyn Fn(&Probe) -> f64| -> Vec<(f64, f64)> {
        probes
            .iter()
            .enumerate()
            .map(|(i, p)| (t(i), f(p)))
            .collect()
    };
    let vel = [
        ("vx", column(&|p| p.velocity[0])),
        ("command vx", column(&|p| p.command[0])),
        ("vy", column(&|p| p.velocity[1])),
        ("command vy", column(&|p| p.command[1])),
        ("yaw rate", column(&|p| p.velocity[2])),
        ("command yaw rate", column(&|p| p.command[2])),
    ];
    let series: Vec<Series<'_>> = vel
        .iter()
        .map(|(name, points)| Series { name, points })
        .collect();
    line_chart(
        &out.join("velocity.png"),
        "Base velocity (yaw frame) against the command",
        "time (s)",
        "m/s, rad/s",
        &series,
    )?;
    // Each foot on its own band: contact 0/1 and the expected stance probability, offset 1.5.
    let mut bands = Vec::new();
    for (f, name) in feet.iter().enumerate() {
        let off = 1.5 * (feet.len() - 1 - f) as f64;
        bands.push((
            format!("{name} in contact"),
            column(&|p| off + f64::from(u8::from(p.foot_force[f] > threshold))),
        ));
        bands.push((
            format!("{name} expected stance"),
            column(&|p| off + p.expected_stance[f]),
        ));
    }
    let series: Vec<Series<'_>> = bands
        .iter()
        .map(|(name, points)| Series { name, points })
        .collect();
    line_chart(
        &out.join("contacts.png"),
        "Foot contacts against the gait's expected stance (one band per foot)",
        "time (s)",
        "contact / E[stance]",
        &series,
    )?;
    Ok(())
}
