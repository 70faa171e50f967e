//! The in-process path of a run (`learner train --local`): the training
//! loop `learner::Trainer::run` over `learner::LocalSource` (`batches_per_update` collectors in
//! this process, seeded as that many workers would be), watched by the run's
//! [`RunObserver`]. The service's path is `server::serve`, the same loop over its workers'
//! batches and the same observer; one run file gives the same weights on both, bit for bit
//! (server/tests/one_loop.rs).

use learner::{CheckpointStore, Limits, LocalSource, TrainError, TrainOutcome, Trainer};

use crate::config::RunConfig;
use crate::observer::RunObserver;

/// Trains `cfg` on `scenario` in this process. `checkpoints` is the store
/// [`crate::rundir::prepare`] opened; with `resume` the loop continues from its newest good
/// checkpoint. `cfg.distributed`'s `max_updates` and `max_failed_updates` apply as they do in
/// the service. The final status.json is written (finished or not) before this returns.
pub fn train(
    cfg: &RunConfig,
    scenario: sim::Scenario,
    checkpoints: CheckpointStore,
    resume: bool,
    observer: &mut RunObserver,
) -> Result<TrainOutcome, TrainError> {
    let trainer = Trainer::new(&cfg.train, scenario, Some(checkpoints), resume)?;
    let mut source = LocalSource::new(&cfg.train, trainer.scenario(), trainer.learner().version());
    let limits = Limits {
        max_updates: cfg.distributed.max_updates,
        max_failed_updates: cfg.distributed.max_failed_updates,
    };
    observer.status().update(|s| {
        s.policy_version = trainer.learner().version();
        s.env_steps = trainer.learner().env_steps();
    });
    let outcome = trainer.run(&mut source, limits, observer)?;
    observer
        .finish(outcome.finished)
        .map_err(|e| TrainError::Observer(e.to_string()))?;
    Ok(outcome)
}
