//! `dppo play` end to end: one episode of a fresh checkpoint gives a trajectory, two charts and
//! a video whose frames show the robot on the terrain (rendered by MuJoCo, headless).

use std::path::Path;

mod common;

use common::{dppo, tiny_run};

/// Luminance of every pixel of each frame.
fn frames(path: &Path) -> (usize, usize, Vec<Vec<u8>>) {
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut d = opts.read_info(std::fs::File::open(path).unwrap()).unwrap();
    let (w, h) = (d.width() as usize, d.height() as usize);
    let mut out = Vec::new();
    while let Some(f) = d.read_next_frame().unwrap() {
        assert_eq!((f.width as usize, f.height as usize), (w, h));
        out.push(
            f.buffer
                .chunks(4)
                .map(|p| ((p[0] as u32 * 3 + p[1] as u32 * 6 + p[2] as u32) / 10) as u8)
                .collect(),
        );
    }
    (w, h, out)
}

#[test]
fn play_writes_a_trajectory_charts_and_a_video_of_the_robot() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    tiny_run(&run);
    let out = dir.path().join("play");
    let o = dppo()
        .args([
            "play",
            "--threads",
            "2",
            "--seconds",
            "1",
            "--terrain",
            "stairs_up:6",
        ])
        .args(["--command", "0.5,0,0.1", "--checkpoint"])
        .arg(&run)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains("ended by") && stdout.contains("distance"),
        "{stdout}"
    );

    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert!(header.contains(&"cmd_wz") && header.contains(&"ankle_roll_l_link_contact"));
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert!(!rows.is_empty() && rows.len() <= 51, "{} rows", rows.len());
    let wz = header.iter().position(|h| *h == "cmd_wz").unwrap();
    assert!(rows.iter().all(|r| r.len() == header.len() && r[wz] == 0.1));
    // Where each foot is: beside the base, on or just above the ground of the flat tile; the
    // strict rule's flag is 0 or 1.
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (x, y) = (col("x"), col("y"));
    for foot in ["ankle_roll_l_link", "ankle_roll_r_link"] {
        let (fx, fy, fz) = (
            col(&format!("{foot}_x")),
            col(&format!("{foot}_y")),
            col(&format!("{foot}_z")),
        );
        let clearance = col(&format!("{foot}_clearance"));
        for r in &rows {
            let reach = ((r[fx] - r[x]).powi(2) + (r[fy] - r[y]).powi(2)).sqrt();
            assert!(reach < 0.6, "{foot} {reach} m from the base");
            assert!(
                (-0.05..0.5).contains(&r[clearance]),
                "{foot} clearance {}",
                r[clearance]
            );
            assert!(r[fz] < r[col("z")], "{foot} above the base");
        }
    }
    let touch = col("excused_touch");
    assert!(rows.iter().all(|r| r[touch] == 0.0 || r[touch] == 1.0));

    for chart in ["velocity.png", "contacts.png"] {
        let bytes = std::fs::read(out.join(chart)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{chart}");
    }

    let (w, h, video) = frames(&out.join("video.gif"));
    assert_eq!((w, h), (640, 360));
    assert!(video.len() >= 10, "{} frames", video.len());
    let first = &video[0];
    // The sky (top rows) and the terrain (bottom rows) differ: the ground is drawn.
    let mean = |rows: std::ops::Range<usize>| {
        let px: Vec<u32> = rows
            .flat_map(|y| (0..w).map(move |x| y * w + x))
            .map(|i| first[i] as u32)
            .collect();
        px.iter().sum::<u32>() as f64 / px.len() as f64
    };
    let (sky, ground) = (mean(0..10), mean(h - 10..h));
    assert!(
        (ground - sky).abs() > 10.0,
        "sky {sky:.0}, ground {ground:.0}"
    );
    // The robot, tracked by the camera, stands out from the ground in the middle of the frame.
    let robot_px = (h / 4..3 * h / 4)
        .flat_map(|y| (w / 3..2 * w / 3).map(move |x| y * w + x))
        .filter(|&i| (first[i] as f64 - ground).abs() > 25.0)
        .count();
    assert!(robot_px > 500, "{robot_px} robot pixels");
}

/// `--perturb` plays under a perturbation of the robustness suite: a sideways push at 5 s shows
/// in the trajectory as a jump of the lateral velocity; a bad one is a one-line error.
#[test]
fn play_under_a_push_shows_the_push_in_the_trajectory() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("play");
    let o = dppo()
        .args([
            "play",
            "--checkpoint",
            "teacher",
            "--threads",
            "1",
            "--no-video",
        ])
        .args([
            "--seconds",
            "6",
            "--command",
            "0.5,0,0",
            "--perturb",
            "push_sideways=1.0",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let (t, vy) = (
        head.iter().position(|c| *c == "t").unwrap(),
        head.iter().position(|c| *c == "vy").unwrap(),
    );
    let rows: Vec<(f64, f64)> = lines
        .map(|l| {
            let v: Vec<f64> = l
                .split(',')
                .map(|x| x.parse().unwrap_or(f64::NAN))
                .collect();
            (v[t], v[vy])
        })
        .collect();
    let peak = |from: f64, to: f64| {
        rows.iter()
            .filter(|r| r.0 >= from && r.0 < to)
            .map(|r| r.1.abs())
            .fold(0.0, f64::max)
    };
    assert!(peak(5.0, 5.3) > 0.5, "after the push {}", peak(5.0, 5.3));
    assert!(peak(1.0, 4.9) < 0.4, "before it {}", peak(1.0, 4.9));
    let o = dppo()
        .args([
            "play",
            "--checkpoint",
            "teacher",
            "--no-video",
            "--perturb",
            "wind=3",
        ])
        .arg("--out")
        .arg(dir.path().join("bad"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("unknown perturbation `wind`"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

/// `--format mp4` writes an H.264 MP4 through `ffmpeg` where it is installed (an `ftyp` box,
/// no temporary file left), and otherwise refuses in one line naming what is missing.
#[test]
fn play_writes_an_mp4_where_ffmpeg_is_installed() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("play");
    let has_ffmpeg = std::process::Command::new("ffmpeg")
        .arg("-version")
        .output()
        .is_ok_and(|o| o.status.success());
    let o = dppo()
        .args([
            "play",
            "--checkpoint",
            "teacher",
            "--threads",
            "1",
            "--seconds",
            "1",
        ])
        .args(["--format", "mp4", "--width", "160", "--height", "90"])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    if has_ffmpeg {
        assert!(o.status.success(), "{err}");
        let bytes = std::fs::read(out.join("video.mp4")).unwrap();
        assert_eq!(&bytes[4..8], b"ftyp", "not an MP4");
        assert!(!out.join("video.tmp.mp4").exists());
        assert!(!out.join("video.gif").exists());
    } else {
        eprintln!("ffmpeg is not installed here: only the refusal is checked");
        assert!(!o.status.success() && err.contains("needs ffmpeg"), "{err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
}

/// The built-in teacher on stairs, its heading held: its shanks touch step nosings (the
/// teacher's own rule excuses them, `env.termination.penalise_only`), and `trajectory.csv` says
/// which shank touched at each step; the strict rule's flag is their union.
#[test]
fn the_trajectory_names_the_shank_that_touched() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("stairs");
    let o = dppo()
        .args([
            "play",
            "--checkpoint",
            "teacher",
            "--terrain",
            "stairs_up:6",
        ])
        .args(["--no-video", "--threads", "1", "--seed", "11"])
        .args(["--set", "env.commands.heading=true", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (any, l, r) = (
        col("excused_touch"),
        col("knee_pitch_l_link_touch"),
        col("knee_pitch_r_link_touch"),
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    let touches = rows.iter().filter(|v| v[any] == 1.0).count();
    assert!(touches > 0, "no touch on the stairs");
    assert!(rows.iter().all(|v| v[any] == v[l].max(v[r])));
    // Going up stairs, a riser is always within reach ahead of some foot, never farther
    // than the half metre read.
    let riser = col("ankle_roll_l_link_riser_ahead");
    let seen: Vec<f64> = rows
        .iter()
        .map(|v| v[riser])
        .filter(|d| d.is_finite())
        .collect();
    assert!(
        seen.len() > rows.len() / 4,
        "{} of {}",
        seen.len(),
        rows.len()
    );
    assert!(seen.iter().all(|d| (0.0..=0.5).contains(d)));
}
