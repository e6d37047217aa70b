//! Argument parsing shared by the diagnostic examples.

use edf_sim::spec::{Scenario, Task};

/// The task (first argument, else `task`) and the scenario (second, else `scenario`); panics
/// with the argument's name on a bad value.
pub fn task_and_scenario(args: &[String], task: &str, scenario: &str) -> (Task, Scenario) {
    let task: Task = args.first().map_or(task, |s| s).parse().expect("task");
    let sc: Scenario = args
        .get(1)
        .map_or(scenario, |s| s)
        .parse()
        .expect("scenario");
    (task, sc)
}
