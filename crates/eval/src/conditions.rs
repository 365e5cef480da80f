//! The seeded sequence of test conditions: trial `k` of a task has the same seed for every
//! method, so methods meet identical chips, cherries, boards and pens.

use serde::Serialize;
use sim::tasks::TaskKind;

/// One test condition.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Condition {
    /// The task.
    #[serde(serialize_with = "task_name")]
    pub task: TaskKind,
    /// Trial index within the task.
    pub trial: u32,
    /// The simulator seed of the trial.
    pub seed: u64,
}

fn task_name<S: serde::Serializer>(t: &TaskKind, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(t.name())
}

/// The seed of trial `trial` of `task` in a run seeded `base`. Evaluation seeds are drawn from
/// the top half of the seed space so they never coincide with demonstration seeds (`0..n`).
pub fn trial_seed(base: u64, task: TaskKind, trial: u32) -> u64 {
    let bytes = [base.to_le_bytes().as_slice(), task.name().as_bytes(), trial.to_le_bytes().as_slice()].concat();
    checkpoint::fnv64(&bytes) | (1 << 63)
}

/// `trials` conditions per task, tasks in the given order.
pub fn conditions(tasks: &[TaskKind], trials: u32, base: u64) -> Vec<Condition> {
    tasks
        .iter()
        .flat_map(|&task| (0..trials).map(move |trial| Condition { task, trial, seed: trial_seed(base, task, trial) }))
        .collect()
}

/// Which seeds an evaluation's conditions use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ConditionSet {
    /// Seeds no demonstration uses ([`trial_seed`]): the real test (the default).
    #[default]
    Fresh,
    /// The demonstrations' own seeds, `base + trial` (what `cargo xtask gen-demos --seed base`
    /// recorded): a memorization check. A policy that fails here does not fit its data.
    Demonstrations,
}

impl std::str::FromStr for ConditionSet {
    type Err = sim::UnknownName;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "fresh" => Ok(Self::Fresh),
            "demos" | "demonstrations" => Ok(Self::Demonstrations),
            other => Err(sim::UnknownName { what: "conditions", got: other.into(), expected: "fresh or demos" }),
        }
    }
}

/// `trials` conditions per task from `set`, tasks in the given order.
pub fn condition_set(set: ConditionSet, tasks: &[TaskKind], trials: u32, base: u64) -> Vec<Condition> {
    match set {
        ConditionSet::Fresh => conditions(tasks, trials, base),
        ConditionSet::Demonstrations => tasks
            .iter()
            .flat_map(|&task| (0..trials).map(move |trial| Condition { task, trial, seed: base + u64::from(trial) }))
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn demonstration_conditions_are_the_demo_seeds() {
        let d = condition_set(ConditionSet::Demonstrations, &[TaskKind::Chip, TaskKind::Cherry], 4, 10);
        assert_eq!(d.iter().map(|c| c.seed).collect::<Vec<_>>(), vec![10, 11, 12, 13, 10, 11, 12, 13]);
        assert_eq!(condition_set(ConditionSet::Fresh, &TaskKind::ALL, 3, 1), conditions(&TaskKind::ALL, 3, 1));
        assert_eq!("demos".parse::<ConditionSet>(), Ok(ConditionSet::Demonstrations));
        assert!("train".parse::<ConditionSet>().unwrap_err().to_string().contains("fresh or demos"));
    }

    #[test]
    fn conditions_are_a_pure_function_of_the_base_seed() {
        let a = conditions(&TaskKind::ALL, 20, 7);
        assert_eq!(a.len(), 80);
        assert_eq!(a, conditions(&TaskKind::ALL, 20, 7));
        assert_ne!(a, conditions(&TaskKind::ALL, 20, 8));
        let seeds: std::collections::BTreeSet<u64> = a.iter().map(|c| c.seed).collect();
        assert_eq!(seeds.len(), 80, "every trial its own seed");
        assert!(a.iter().all(|c| c.seed >= 1 << 63));
        // A task's conditions do not depend on which other tasks are evaluated.
        let wiping_only = conditions(&[TaskKind::Wiping], 20, 7);
        assert_eq!(wiping_only[..], a[40..60]);
    }
}
