//! `dppo plot RUN_DIR`: learning curves as PNGs from the run's own `progress.csv` (and the
//! numbered files a resumed run with other columns continues in), against env steps.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use dppo_metrics::plot::{Series, line_chart};

/// Options of `dppo plot`.
#[derive(Args)]
pub struct PlotArgs {
    /// The run folder.
    pub run: PathBuf,
    /// Where the PNGs go (default: `RUN/plots`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Each chart: file, title, y axis, and the CSV columns it draws (legend = the column's last part).
const CHARTS: [(&str, &str, &str, &[&str]); 6] = [
    (
        "return.png",
        "Mean episode return",
        "return",
        &["Train/mean_reward"],
    ),
    (
        "episode_length.png",
        "Mean episode length",
        "steps",
        &["Train/mean_episode_length"],
    ),
    (
        "terrain_level.png",
        "Mean curriculum level",
        "level",
        &["Episode/terrain_level"],
    ),
    (
        "eval.png",
        "Evaluation suite",
        "rate",
        &["Eval/success_rate", "Eval/fall_rate"],
    ),
    (
        "tracking.png",
        "Velocity tracking error (episode means)",
        "m/s, rad/s",
        &[
            "Episode/tracking_error_vx",
            "Episode/tracking_error_vy",
            "Episode/tracking_error_yaw",
            "Eval/tracking_error_vx",
        ],
    ),
    (
        "action_std.png",
        "Policy noise σ",
        "σ",
        &["Policy/mean_noise_std"],
    ),
];

pub fn run(args: &PlotArgs) -> Result<()> {
    let table = read_progress(&args.run)?;
    let out = args.out.clone().unwrap_or_else(|| args.run.join("plots"));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let steps = "Train/total_env_steps";
    let mut written = Vec::new();
    for (file, title, y_label, columns) in CHARTS {
        let lines: Vec<(String, Vec<(f64, f64)>)> = columns
            .iter()
            .map(|c| {
                let points = table
                    .values()
                    .filter_map(|row| Some((row.get(steps)? / 1e6, *row.get(*c)?)))
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                    .collect::<Vec<_>>();
                (c.rsplit('/').next().unwrap_or(c).to_string(), points)
            })
            .filter(|(_, p)| !p.is_empty())
            .collect();
        if lines.is_empty() {
            continue;
        }
        let series: Vec<Series<'_>> = lines
            .iter()
            .map(|(name, points)| Series { name, points })
            .collect();
        line_chart(
            &out.join(file),
            title,
            "env steps (millions)",
            y_label,
            &series,
        )?;
        written.push(file);
    }
    println!(
        "plot: {} iterations; wrote {} in {}",
        table.len(),
        written.join(", "),
        out.display()
    );
    Ok(())
}

/// Rows keyed by iteration, merged over `progress.csv`, `progress.1.csv`, … in that order (a
/// later file's row for an iteration replaces an earlier one's).
pub(crate) fn read_progress(run: &Path) -> Result<BTreeMap<u64, BTreeMap<String, f64>>> {
    let mut files = vec![run.join("progress.csv")];
    files.extend(
        (1..)
            .map(|n| run.join(format!("progress.{n}.csv")))
            .take_while(|p| p.is_file()),
    );
    if !files[0].is_file() {
        bail!(
            "{} has no progress.csv: is it a training run folder?",
            run.display()
        );
    }
    let mut table = BTreeMap::new();
    for path in files {
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines
            .next()
            .with_context(|| format!("{} is empty", path.display()))?
            .split(',')
            .collect();
        for (n, line) in lines.enumerate() {
            let values: Vec<f64> = line
                .split(',')
                .map(|v| v.trim().parse::<f64>().unwrap_or(f64::NAN))
                .collect();
            if values.len() != header.len() {
                bail!(
                    "{} line {}: {} values for {} columns",
                    path.display(),
                    n + 2,
                    values.len(),
                    header.len()
                );
            }
            let row: BTreeMap<String, f64> = header
                .iter()
                .zip(&values)
                .map(|(k, v)| (k.to_string(), *v))
                .collect();
            let it = row.get("iteration").copied().unwrap_or(f64::NAN);
            if it.is_finite() {
                table.insert(it as u64, row);
            }
        }
    }
    Ok(table)
}
