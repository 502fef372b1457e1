//! `dppo train --stage student`: the D-PPO student and its baselines on the humanoid.
//!
//! The student has the teacher's networks (read from the teacher checkpoint's sidecar) with the
//! actor's `scan_clean` switched to the noisy `scan`; the critic keeps its privileged view. The method, the teacher's checkpoint and α, β go into the run's
//! `config.toml` (`[train.student]`), so `--resume` reattaches the same teacher; the gait clock's
//! action settings come from the teacher's run config, as its networks do.

use std::path::Path;

use anyhow::{Context, Result, bail};
use clap::ValueEnum;
use dppo_rl::algorithms::{StudentConfig, StudentMethod};
use dppo_rl::{OnPolicyRunner, Teacher, checkpoint};
use dppo_vecenv::EnvSpec;

/// `--method` of `dppo train --stage student`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// Distillation-PPO: α·‖π_teacher − π_student‖² + β·L_PPO, from the teacher's weights.
    Dppo,
    /// Distillation only (DAgger), from the teacher's weights.
    Distill,
    /// PPO alone from a fresh initialisation.
    Rl,
    /// PPO alone from the teacher's weights.
    RlInit,
}

impl From<MethodArg> for StudentMethod {
    fn from(m: MethodArg) -> Self {
        match m {
            MethodArg::Dppo => StudentMethod::Dppo,
            MethodArg::Distill => StudentMethod::Distill,
            MethodArg::Rl => StudentMethod::Rl,
            MethodArg::RlInit => StudentMethod::RlInit,
        }
    }
}

/// The teacher a humanoid student learns from when `--teacher` is not given.
const BUILTIN_TEACHER: &str = "teacher";

/// The scan group the teacher reads and the one its student reads in its place.
const CLEAN_SCAN: &str = "scan_clean";
const NOISY_SCAN: &str = "scan";

/// Makes `cfg` a student's: the teacher's networks with the noisy scan, and `[train.student]`
/// naming the method and the teacher (α and β kept from the config when it sets them).
pub fn configure(
    cfg: &mut crate::config::Config,
    method: StudentMethod,
    teacher: Option<&Path>,
) -> Result<()> {
    // The humanoid's default teacher is the built-in one; the toy task ships none.
    let teacher = match (teacher, cfg.task) {
        (Some(p), _) => p,
        (None, crate::config::Task::Humanoid) => Path::new(BUILTIN_TEACHER),
        (None, task) => bail!(
            "--stage student on the {} task needs --teacher CHECKPOINT (a teacher's \
             model_N or its run folder)",
            task.name()
        ),
    };
    let stem = crate::policy::resolve_checkpoint(teacher)
        .with_context(|| format!("--teacher {}", teacher.display()))?;
    let stem = std::path::absolute(&stem).unwrap_or(stem);
    let saved =
        checkpoint::saved_config(&stem).with_context(|| format!("--teacher {}", stem.display()))?;
    if saved.student.is_some() {
        bail!(
            "--teacher {}: that checkpoint is a student's, not a teacher's",
            stem.display()
        );
    }
    let mut policy = saved.policy;
    let actor = &mut policy.actor;
    let slots = std::iter::once(&mut actor.scan_group).chain(actor.groups.iter_mut());
    let mut switched = 0;
    for g in slots.filter(|g| *g == CLEAN_SCAN) {
        *g = NOISY_SCAN.into();
        switched += 1;
    }
    if switched == 0 {
        bail!(
            "--teacher {}: its actor does not read `{CLEAN_SCAN}` (it reads {}), so there is no \
             clean view for the student to replace",
            stem.display(),
            policy.actor.all_groups().join(", ")
        );
    }
    cfg.train.policy = policy;
    adopt_teacher_gait(cfg, &stem)?;
    let mut student = cfg.train.student.clone().unwrap_or_default();
    student.method = method;
    student.teacher = stem.to_string_lossy().into_owned();
    student.validate()?;
    cfg.train.student = Some(student);
    Ok(())
}

/// Gives the student the teacher's gait clock as an action: whether the policy sets the phase
/// rate and whether that rate is held per swing change what an action means, so a student that
/// differs from its teacher there would learn from labels it cannot act out. Read from the
/// `config.toml` of the teacher's run folder; a teacher without one keeps the student's config.
fn adopt_teacher_gait(cfg: &mut crate::config::Config, stem: &Path) -> Result<()> {
    let Some(file) = stem
        .parent()
        .map(|d| d.join(crate::run_dir::CONFIG_FILE))
        .filter(|p| p.is_file())
    else {
        return Ok(());
    };
    let text = std::fs::read_to_string(&file)
        .with_context(|| format!("--teacher: cannot read {}", file.display()))?;
    let teacher = crate::config::Config::from_toml_str(&text)
        .with_context(|| format!("--teacher: {}", file.display()))?;
    check_same_observations(cfg, &teacher)
        .with_context(|| format!("--teacher {}", file.display()))?;
    if cfg.robot != teacher.robot {
        let name = |r: &Option<std::path::PathBuf>| {
            r.as_ref().map_or("the built-in humanoid".to_string(), |p| {
                p.display().to_string()
            })
        };
        bail!(
            "--teacher {}: the student's robot ({}) is not its teacher's ({}): pass the teacher's --robot",
            file.display(),
            name(&cfg.robot),
            name(&teacher.robot)
        );
    }
    let (from, to) = (&teacher.env.gait, &mut cfg.env.gait);
    to.phase_rate_action = from.phase_rate_action;
    to.phase_rate_per_swing = from.phase_rate_per_swing;
    Ok(())
}

/// A student observes what its teacher observed: the same scan grid (`env.scan`) and the same
/// observation scales and clips (`env.observations`, its noise aside — the student's world may
/// be noisier). The group widths alone would let a grid of other spacing, or another scale,
/// through, and the teacher's labels would then answer observations it never saw.
fn check_same_observations(
    student: &crate::config::Config,
    teacher: &crate::config::Config,
) -> Result<()> {
    fn table<T: serde::Serialize>(v: &T) -> Result<toml::Table> {
        Ok(toml::Table::try_from(v)?)
    }
    let pairs = [
        (
            "env.scan",
            table(&student.env.scan)?,
            table(&teacher.env.scan)?,
        ),
        (
            "env.observations",
            table(&student.env.observations)?,
            table(&teacher.env.observations)?,
        ),
    ];
    for (section, mine, theirs) in pairs {
        for (key, value) in &mine {
            if key.starts_with("noise_") {
                continue;
            }
            let other = theirs.get(key);
            if other != Some(value) {
                bail!(
                    "the student's {section}.{key} = {value} differs from its teacher's {}: a student must observe what its teacher observed",
                    other.map_or("(none)".to_string(), |v| v.to_string())
                );
            }
        }
    }
    Ok(())
}

/// Attaches the teacher a student's config names: its weights and statistics to start from
/// (a fresh run of a method that starts from it) and its labels (methods that learn from it).
pub fn attach_teacher(runner: &mut OnPolicyRunner, spec: &EnvSpec, fresh: bool) -> Result<()> {
    let Some(s) = runner.config().student.clone() else {
        return Ok(());
    };
    let stem = crate::builtin::restore(Path::new(&s.teacher))?;
    let teacher = Teacher::from_checkpoint(&stem, spec)
        .with_context(|| format!("the student's teacher {}", stem.display()))?;
    if fresh && s.method.starts_from_teacher() {
        runner.start_from(&teacher)?;
    }
    if s.method.uses_teacher_labels() {
        runner.set_teacher(teacher)?;
    }
    Ok(())
}

/// The config section a student's run keeps, for messages.
pub fn describe(s: &StudentConfig) -> String {
    match s.method {
        StudentMethod::Dppo => format!(
            "{} (α {} · distillation + β {} · PPO) from teacher {}",
            s.method.name(),
            s.distill_weight,
            s.ppo_weight,
            s.teacher
        ),
        StudentMethod::Rl => format!("{} (PPO from scratch, no teacher)", s.method.name()),
        m => format!("{} from teacher {}", m.name(), s.teacher),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A teacher run folder: the built-in teacher's sidecar beside a `config.toml` whose gait
    /// sets the phase rate per swing.
    fn teacher_with_rate(dir: &Path) -> std::path::PathBuf {
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../checkpoints/teacher");
        let sidecar = std::fs::read_dir(&shipped)
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| {
                p.extension().is_some_and(|x| x == "json")
                    && !p.to_string_lossy().contains("curriculum")
            })
            .expect("the built-in teacher's sidecar");
        std::fs::copy(&sidecar, dir.join(sidecar.file_name().unwrap())).unwrap();
        let mut cfg = crate::config::Config::default();
        cfg.env.gait.phase_rate_action = Some([0.6, 1.4]);
        cfg.env.gait.phase_rate_per_swing = true;
        std::fs::write(dir.join(crate::run_dir::CONFIG_FILE), cfg.to_toml()).unwrap();
        dir.join(sidecar.file_stem().unwrap())
    }

    #[test]
    fn a_student_acts_with_its_teachers_gait_clock() {
        let dir = tempfile::tempdir().unwrap();
        let stem = teacher_with_rate(dir.path());
        let mut cfg = crate::config::Config::default();
        assert_eq!(cfg.env.gait.phase_rate_action, None);
        configure(&mut cfg, StudentMethod::Dppo, Some(&stem)).unwrap();
        assert_eq!(cfg.env.gait.phase_rate_action, Some([0.6, 1.4]));
        assert!(cfg.env.gait.phase_rate_per_swing);
        assert_eq!(
            cfg.train.student.unwrap().teacher,
            std::path::absolute(&stem).unwrap().to_string_lossy()
        );
    }
}
