//! Argument parsing shared by the diagnostic examples.

use edf_sim::spec::{Scenario, Task};

/// The task (first argument, default `bowls-on-dishes`) and the scenario (second, default
/// `default`); panics with the argument's name on a bad value.
pub fn task_and_scenario(args: &[String]) -> (Task, Scenario) {
    let task: Task = args
        .first()
        .map_or("bowls-on-dishes", |s| s)
        .parse()
        .expect("task");
    let sc: Scenario = args
        .get(1)
        .map_or("default", |s| s)
        .parse()
        .expect("scenario");
    (task, sc)
}
