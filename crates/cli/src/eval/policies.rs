//! The policies `edf eval` can run (`--policy`), each an [`edf_sim::eval::Policy`] whose
//! record is a [`Decided`] stage: the trained EDF policy ([`Trained`], wrapping
//! [`Policy::sample`]), the scripted oracle ([`Oracle`]), and the trained place after the
//! oracle's pick ([`ScriptedPick`], `--scripted-pick`). A new baseline is one more
//! implementation here and one more [`PolicyKind`]; the runner does not change.

use edf_sim::demo::{DemoNoise, ScriptedOracle};
use edf_sim::eval::{Decision, Policy as SimPolicy, PolicyError};
use edf_sim::observe::Observation;
use edf_sim::spec::EpisodeSpec;
use rand_chacha::{ChaCha8Rng, ChaCha12Rng};

use super::policy::{Policy, StageSample};
use crate::run::Stage;

/// Which policy `edf eval` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum PolicyKind {
    /// The trained models of `--run` (sampled, ranked by the critic).
    #[default]
    Trained,
    /// The scripted oracle with its default pose noise (privileged: it reads the scene's
    /// ground truth, not the clouds).
    Oracle,
    /// The SE(3)-DiF models of an `edf train --model se3dif` run (what `trained` runs for
    /// such a run).
    Se3dif,
}

impl PolicyKind {
    /// The name on the command line and in the report.
    pub fn name(self) -> &'static str {
        match self {
            PolicyKind::Trained => "trained",
            PolicyKind::Oracle => "oracle",
            PolicyKind::Se3dif => "se3dif",
        }
    }
}

/// One decided stage: the samples and timings (the episode times the policy's calls as a
/// whole, observation rendering included).
#[derive(Debug, Clone)]
pub struct Decided {
    /// The stage's samples and the chosen pose (a scripted pose has no samples).
    pub sample: StageSample,
}

/// The trained policy of one episode, drawing from the episode's stream.
pub struct Trained<'p, 'a> {
    /// The models, the cascade and the ranking.
    pub policy: &'p Policy<'a>,
    /// The episode's stream (pick, then place, of every step in turn).
    pub rng: ChaCha8Rng,
}

impl Trained<'_, '_> {
    fn decide(
        &mut self,
        stage: Stage,
        obs: &Observation<'_>,
    ) -> Result<Decision<Decided>, PolicyError> {
        let scene = obs.scene_cloud().map_err(PolicyError::failed)?;
        let grasp = obs.grasp_cloud().map_err(PolicyError::failed)?;
        let sample = self
            .policy
            .sample(stage, scene, grasp, &mut self.rng)
            .map_err(PolicyError::failed)?;
        Ok(Decision::new(sample.best, Decided { sample }))
    }
}

impl SimPolicy for Trained<'_, '_> {
    type Record = Decided;

    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<Decided>, PolicyError> {
        self.decide(Stage::Pick, obs)
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<Decided>, PolicyError> {
        self.decide(Stage::Place, obs)
    }
}

/// The scripted oracle of one episode ([`ScriptedOracle::for_episode`], default noise), its
/// poses recorded as scripted stages.
pub struct Oracle(pub ScriptedOracle<ChaCha12Rng>);

impl Oracle {
    /// The oracle of `spec`.
    pub fn for_episode(spec: &EpisodeSpec) -> Self {
        Self(ScriptedOracle::for_episode(spec, DemoNoise::default()))
    }
}

fn scripted<R>(d: Decision<R>) -> Decision<Decided> {
    Decision::new(
        d.tcp,
        Decided {
            sample: StageSample::scripted(d.tcp),
        },
    )
}

impl SimPolicy for Oracle {
    type Record = Decided;

    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<Decided>, PolicyError> {
        self.0.pick(obs).map(scripted)
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<Decided>, PolicyError> {
        self.0.place(obs).map(scripted)
    }
}

/// The oracle's pick (with its pose noise), then the trained place: evaluates the place
/// models alone (`--scripted-pick`).
pub struct ScriptedPick<P> {
    /// The oracle whose picks run.
    pub oracle: Oracle,
    /// The policy whose places run ([`Trained`] or the SE(3)-DiF one).
    pub trained: P,
}

impl<'a, P: SimPolicy<Record = Decided> + 'a> ScriptedPick<P> {
    /// `trained` for the episode `spec`, behind the oracle's picks when `scripted_pick` is set
    /// (`--scripted-pick`).
    pub fn boxed_if(
        scripted_pick: bool,
        spec: &EpisodeSpec,
        trained: P,
    ) -> Box<dyn SimPolicy<Record = Decided> + 'a> {
        if scripted_pick {
            Box::new(Self {
                oracle: Oracle::for_episode(spec),
                trained,
            })
        } else {
            Box::new(trained)
        }
    }
}

impl<P: SimPolicy<Record = Decided>> SimPolicy for ScriptedPick<P> {
    type Record = Decided;

    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<Decided>, PolicyError> {
        self.oracle.pick(obs)
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<Decided>, PolicyError> {
        self.trained.place(obs)
    }
}
