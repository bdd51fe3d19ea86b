//! The agent an evaluation runs, as `adanav eval`, `adanav serve`, the study and the Python
//! package take it from their settings: a heuristic trigger ([`Reasoning`]: none, always,
//! every N decisions, random at a rate) or a lambda-based one ([`LearnedPolicy`]: the UAR
//! block, its prior and lambda, fused into p_final by Eq. 9), the modes, the simulator
//! settings, the parse fallback and the root seed ([`AgentSpec`]); [`AgentSpec::build`]
//! makes the core [`Agent`] for a model's feature sizes.

use std::path::Path;

use adanav::{
    Agent, AgentConfig, ModeSet, ModeSetKind, PriorConfig, Trigger, TriggerConfig, TriggerKind,
    UarBlock,
};
use adanav_model::sim_env::SimEnvConfig;
use adanav_sim::Action;

use crate::error::{file_err, EvalRunError};

/// When the agent reasons.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reasoning {
    /// Never.
    None,
    /// At every decision step.
    Always,
    /// Every N decision steps, starting at the first.
    Every(u32),
    /// At each decision step with this probability (the "random, matched rate" baseline).
    Random(f64),
}

impl std::str::FromStr for Reasoning {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Reasoning::None),
            "always" => Ok(Reasoning::Always),
            _ => {
                if let Some(r) = s.strip_prefix("random-") {
                    return r
                        .parse::<f64>()
                        .ok()
                        .filter(|r| (0.0..=1.0).contains(r))
                        .map(Reasoning::Random)
                        .ok_or_else(|| format!("`{s}`: random-P needs P in [0, 1]"));
                }
                s.strip_prefix("every-")
                    .and_then(|n| n.parse::<u32>().ok())
                    .filter(|n| *n >= 1)
                    .map(Reasoning::Every)
                    .ok_or_else(|| format!("`{s}`: use none, always, every-N (N >= 1) or random-P"))
            }
        }
    }
}

/// A lambda-based reasoning trigger for evaluation (AdaNav Eq. 9 with a fixed lambda):
/// `prior_only` ("w/o RL", lambda 1), `learned_only` ("w/o HP", lambda 0) or `ada_nav`
/// (lambda = the training schedule's final value), with the trained UAR block and the
/// calibrated prior.
#[derive(Debug, Clone)]
pub struct LearnedPolicy {
    /// Trigger kind: `PriorOnly`, `LearnedOnly` or `AdaNav`.
    pub kind: TriggerKind,
    /// The trained UAR block (required unless `PriorOnly`).
    pub uar: Option<UarBlock>,
    /// The prior, tau0 calibrated.
    pub prior: PriorConfig,
    /// lambda of `AdaNav`.
    pub lambda: f64,
    /// The history features the block was trained with (the training run's
    /// `agent.history`; the default for the prior alone).
    pub history: adanav::HistoryConfig,
    /// A budget operating point: reason when p_final's reasoning mass reaches it
    /// ([`adanav::Trigger::threshold`]); `None` is the paper's argmax.
    pub threshold: Option<f64>,
}

impl LearnedPolicy {
    /// The trained policy of an `adanav train` run directory as a trigger of `kind`, with
    /// the modes it was trained with: its block, prior, history features and lambda where
    /// training stopped (0 at the end of an annealed run). The one loader of a trained run
    /// (CLI, study, Python).
    pub fn from_run(
        dir: &Path,
        kind: TriggerKind,
    ) -> Result<(LearnedPolicy, ModeSetKind), EvalRunError> {
        let meta = adanav::checkpoint::load_meta(dir)?.ok_or_else(|| {
            file_err(
                &dir.join(adanav::checkpoint::CHECKPOINT_FILE),
                "missing: this is not a training run (train one with adanav train --out)",
            )
        })?;
        let uar = UarBlock::load(&dir.join(&meta.uar_file), meta.dims)?;
        let lambda = adanav::schedule::lambda_at(
            &meta.config.schedule,
            meta.iterations_done,
            meta.config.iterations,
        );
        Ok((
            LearnedPolicy {
                kind,
                uar: Some(uar),
                prior: meta.config.prior,
                lambda,
                history: meta.config.agent.history,
                threshold: None,
            },
            meta.config.modes,
        ))
    }

    /// The prior alone ("w/o RL") with a calibrated `prior`.
    pub fn prior_only(prior: PriorConfig) -> LearnedPolicy {
        LearnedPolicy {
            kind: TriggerKind::PriorOnly,
            uar: None,
            prior,
            lambda: 1.0,
            history: adanav::HistoryConfig::default(),
            threshold: None,
        }
    }
}

/// What the agent of a run is made of, as `adanav eval` and `adanav serve` take it from
/// their flags: the trigger, the modes, the simulator settings the loop caps itself with,
/// the parse fallback and the root seed.
#[derive(Debug, Clone)]
pub struct AgentSpec {
    /// Heuristic trigger (ignored when `policy` is given).
    pub reasoning: Reasoning,
    /// Enabled modes.
    pub modes: ModeSetKind,
    /// A lambda-based trigger.
    pub policy: Option<LearnedPolicy>,
    /// Simulator settings (step budget, success radius).
    pub sim: SimEnvConfig,
    /// Primitive taken on a parse failure.
    pub parse_fallback: Action,
    /// Root seed.
    pub seed: u64,
}

impl AgentSpec {
    /// The agent of `reasoning` (or, when given, the lambda-based `policy`) over `modes`,
    /// on the default simulator settings, stopping on an unparsable action text (the
    /// parser's default fallback), root seed 0; set the other fields by struct update.
    pub fn new(reasoning: Reasoning, modes: ModeSetKind, policy: Option<LearnedPolicy>) -> Self {
        AgentSpec {
            reasoning,
            modes,
            policy,
            sim: SimEnvConfig::default(),
            parse_fallback: adanav_model::parse::ParserConfig::default()
                .fallback
                .action(),
            seed: 0,
        }
    }
}

/// The trigger of a heuristic `reasoning` or, when given, a lambda-based `policy`, with
/// the policy's UAR block and prior: how every evaluation (the CLI's, the server's, the
/// Python step-by-step trigger) builds it.
pub fn build_trigger(
    reasoning: Reasoning,
    policy: Option<&LearnedPolicy>,
) -> Result<(Trigger, Option<UarBlock>, PriorConfig), EvalRunError> {
    let heuristic = |kind, interval| TriggerConfig {
        kind,
        interval,
        ..TriggerConfig::default()
    };
    let (cfg, lambda, uar, prior) = match policy {
        Some(p) => {
            let t = Trigger::from_config(&heuristic(p.kind, 1), p.lambda)?;
            return Ok((t.with_threshold(p.threshold), p.uar.clone(), p.prior));
        }
        None => {
            let cfg = match reasoning {
                Reasoning::None => heuristic(TriggerKind::None, 1),
                Reasoning::Always => heuristic(TriggerKind::Always, 1),
                Reasoning::Every(n) => heuristic(TriggerKind::Interval, n),
                Reasoning::Random(rate) => TriggerConfig {
                    kind: TriggerKind::Random,
                    random_rate: rate,
                    ..TriggerConfig::default()
                },
            };
            (cfg, 1.0, None, PriorConfig::default())
        }
    };
    Ok((Trigger::from_config(&cfg, lambda)?, uar, prior))
}

impl AgentSpec {
    /// The agent of this spec: builds its trigger and checks a UAR block against the
    /// model's feature sizes `dims` and the modes. One construction for evaluation, serving
    /// and the budget search.
    pub fn build(&self, dims: adanav::FeatureDims) -> Result<Agent, EvalRunError> {
        let spec = self;
        let modes = ModeSet::from_kind(&spec.modes)?;
        let (trigger, uar, prior) = build_trigger(spec.reasoning, spec.policy.as_ref())?;
        if trigger.needs_uar() && uar.is_none() {
            return Err(adanav::CoreError::config(
                "policy.uar",
                "this trigger needs a trained UAR block (adanav train)",
            )
            .into());
        }
        if let Some(u) = &uar {
            let (have, d) = (dims, u.dims());
            if (d.obs, d.instr, d.outputs) != (have.obs, have.instr, modes.num_outputs()) {
                return Err(adanav::CoreError::config(
                    "policy.uar",
                    format!(
                        "the UAR block was trained for obs {} / instr {} features and {} outputs, \
                         but this model gives {} / {} and the modes give {} outputs: evaluate \
                         with the model and --modes it was trained with",
                        d.obs,
                        d.instr,
                        d.outputs,
                        have.obs,
                        have.instr,
                        modes.num_outputs()
                    ),
                )
                .into());
            }
        }
        Ok(Agent {
            modes,
            uar,
            trigger,
            prior,
            cfg: AgentConfig {
                max_steps: spec.sim.agent.max_steps as u32,
                parse_fallback: spec.parse_fallback,
                history: spec
                    .policy
                    .as_ref()
                    .map_or_else(adanav::HistoryConfig::default, |p| p.history),
                ..AgentConfig::default()
            },
            success_distance: spec.sim.agent.success_distance,
            seed: spec.seed,
            scripts: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::Reasoning;

    #[test]
    fn reasoning_flags() {
        assert_eq!("none".parse::<Reasoning>(), Ok(Reasoning::None));
        assert_eq!("every-3".parse::<Reasoning>(), Ok(Reasoning::Every(3)));
        assert!("every-0".parse::<Reasoning>().is_err());
        assert!("sometimes".parse::<Reasoning>().is_err());
    }
}
