//! The shared network with its RMSProp statistics and counters: everything the agent crate
//! does for the learner, behind one type owned by the learner's model thread.

use crate::timing::{self, Span};
use rally_agent::checkpoint::{self, Counters};
use rally_agent::{codec, optim};
use rally_agent::{
    ActorCritic, AgentError, Dtype, HeadKind, ModelConfig, RmsProp, RmsPropConfig, UpdateStep,
    NUM_CLASSES,
};
use rally_bus::{Gradients, GradientsKind, OptimizerSettings, Weights};
use std::path::Path;
use std::time::Instant;

/// The learner's network, optimizer and counters.
pub struct Trainer {
    model: ActorCritic,
    optimizer: RmsProp,
    counters: Counters,
    model_id: String,
    /// Classes of a discrete policy head (None for a continuous one).
    classes: Option<usize>,
    /// The configured optimizer settings; the learning rate in use is `base.lr * lr_scale`.
    base: RmsPropConfig,
    lr_scale: f64,
}

impl Trainer {
    /// A fresh network (version 0) on `device`.
    pub fn new(
        model_cfg: &ModelConfig,
        optim_cfg: &RmsPropConfig,
        device: tch::Device,
    ) -> Result<Trainer, AgentError> {
        let model = ActorCritic::try_new(model_cfg, device)?;
        let optimizer = RmsProp::new(&model, optim_cfg.clone());
        Ok(Trainer {
            model_id: model_cfg.id(),
            classes: (model_cfg.head == HeadKind::Discrete).then_some(NUM_CLASSES),
            model,
            optimizer,
            counters: Counters::default(),
            base: optim_cfg.clone(),
            lr_scale: 1.0,
        })
    }

    /// Scales the learning rate from now on (time-based annealing: 1 at the start of a budget,
    /// 0 at its end), on top of the env-step annealing of the optimizer's own config.
    pub fn set_lr_scale(&mut self, scale: f64) {
        let scale = if scale.is_finite() {
            scale.clamp(0.0, 1.0)
        } else {
            1.0
        };
        if scale != self.lr_scale {
            self.lr_scale = scale;
            self.optimizer.set_config(RmsPropConfig {
                lr: self.base.lr * scale,
                ..self.base.clone()
            });
        }
    }

    /// The env steps the learning rate is annealed over (0: none).
    pub fn step_budget(&self) -> u64 {
        self.base.anneal_env_steps
    }

    /// The learning rate's shape over a budget (the optimizer config's).
    pub fn lr_schedule(&self) -> &rally_agent::LrSchedule {
        &self.base.lr_schedule
    }

    pub fn lr_scale(&self) -> f64 {
        self.lr_scale
    }

    /// The learning rate the next update is applied with (both annealings in).
    pub fn learning_rate(&self) -> f64 {
        self.optimizer.lr_at(self.counters.env_steps)
    }

    /// The size of the policy's action set, when it is discrete (for the entropy's maximum).
    pub fn action_classes(&self) -> Option<usize> {
        self.classes
    }

    /// The network, optimizer state and counters saved in `path`.
    pub fn resume(
        model_cfg: &ModelConfig,
        optim_cfg: &RmsPropConfig,
        device: tch::Device,
        path: &Path,
    ) -> Result<Trainer, AgentError> {
        let mut trainer = Trainer::new(model_cfg, optim_cfg, device)?;
        trainer.counters =
            checkpoint::load(path, &mut trainer.model, Some(&mut trainer.optimizer))?;
        Ok(trainer)
    }

    pub fn model_id(&self) -> &str {
        &self.model_id
    }

    pub fn version(&self) -> u64 {
        self.counters.version
    }

    pub fn env_steps(&self) -> u64 {
        self.counters.env_steps
    }

    /// Milliseconds trained over the run's sessions, as of the last [`Trainer::set_train_ms`]
    /// (or the checkpoint resumed from).
    pub fn train_ms(&self) -> u64 {
        self.counters.train_ms
    }

    /// Records the run's training time so far (saved with the next checkpoint).
    pub fn set_train_ms(&mut self, ms: u64) {
        self.counters.train_ms = ms;
    }

    /// Checks and applies one gradient message, bumping the version. Validation of the
    /// message's model and values is the caller's; a shape mismatch is reported here. Returns
    /// how far the update moved the parameters.
    /// A host's weights change (`local_steps`) is added as it is: its own RMSProp took the
    /// steps, with the settings these weights carried to it.
    pub fn apply(&mut self, grads: &Gradients) -> Result<UpdateStep, ApplyError> {
        let kind = GradientsKind::try_from(grads.kind).map_err(|_| ApplyError::Kind(grads.kind))?;
        let checking = Instant::now();
        let checked = codec::check_gradients(&self.model, grads).map_err(ApplyError::Mismatch)?;
        timing::record(Span::Decode, checking);
        self.counters.env_steps += u64::from(grads.env_steps);
        let stepping = Instant::now();
        let step = match kind {
            GradientsKind::Loss => self
                .optimizer
                .apply_checked(&mut self.model, &checked, self.counters.env_steps)
                .map_err(ApplyError::Optimizer)?,
            GradientsKind::WeightsChange => UpdateStep {
                norm: optim::add_checked(&mut self.model, &checked)
                    .map_err(ApplyError::Optimizer)?,
                scale: 1.0,
            },
        };
        timing::record(Span::Optimizer, stepping);
        self.counters.version += 1;
        self.counters.updates += 1;
        Ok(step)
    }

    /// The current parameters as a bus message, in `dtype`, with the optimizer's settings for
    /// the next update (hosts that take their own steps use them).
    pub fn weights(&self, dtype: Dtype) -> Weights {
        let mut weights = codec::encode_weights(
            &self.model,
            self.counters.version,
            self.counters.env_steps,
            dtype,
        );
        let config = self.optimizer.config();
        weights.optimizer = Some(OptimizerSettings {
            lr: self.learning_rate(),
            alpha: config.alpha,
            eps: config.eps,
            max_update_norm: config.max_update_norm,
        });
        weights
    }

    /// Saves parameters, optimizer state and counters.
    pub fn save(&self, path: &Path) -> Result<(), AgentError> {
        checkpoint::save(path, &self.model, Some(&self.optimizer), self.counters)
    }
}

/// Why an update was not applied.
#[derive(Debug, thiserror::Error)]
pub enum ApplyError {
    #[error("{0}")]
    Mismatch(codec::CodecError),
    #[error("{0}")]
    Optimizer(AgentError),
    #[error(
        "gradients kind {0} is not one this learner knows (0 loss gradients, 1 a weights change)"
    )]
    Kind(i32),
}
