//! Configuration of the AdaNav core: serde structs with every default written out, so a
//! TOML or JSON file may name only what it changes. Each field's doc gives units and default.

use adanav_sim::Action;
use serde::{Deserialize, Serialize};

use crate::entropy::EntropyBound;
use crate::error::{CoreError, Result};
use crate::history::HistoryConfig;
use crate::mode::ModeSetKind;

/// The units `delta` and `sigma` are given in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PriorUnits {
    /// Nats of action entropy, as the paper states them (delta 0.2, sigma 0.15 for a 7B
    /// VLM) (default).
    #[default]
    Nats,
    /// Multiples of `spread`, the standard deviation of the calibrated per-episode maxima
    /// ([`crate::Calibration::spread`]): the thresholds follow the base model's own
    /// entropy distribution. A small model whose H_score spans 0.45-0.6 nats never reaches
    /// the second or third centre at the paper's nats, so its prior only ever proposes the
    /// first mode.
    Spread,
}

/// The uncertainty prior (Eq. 8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PriorConfig {
    /// tau0, nats: the uncertainty threshold; normally replaced by the calibrated value
    /// (default: 1.0, a placeholder until `calibrate` has run).
    pub tau0: f64,
    /// delta: spacing of the output centres, in `units` (default: 0.2).
    pub delta: f64,
    /// sigma: width of the Laplace-shaped bumps, in `units` (default: 0.15).
    pub sigma: f64,
    /// Where the centres sit, in units of delta: `tau_k = tau0 + (k + centre_offset) delta`
    /// (default: -0.5, so the no-reasoning and first-mode centres straddle tau0 and the
    /// prior's argmax starts to reason exactly where H_score crosses tau0; 0 is the literal
    /// reading of Eq. 8, with tau0 the no-reasoning centre and the switch at tau0 + delta / 2).
    pub centre_offset: f64,
    /// Units of `delta` and `sigma` (default: nats, the paper's).
    pub units: PriorUnits,
    /// The calibrated spread, nats, that `spread` units multiply (set from the calibration
    /// with tau0; unused in nats) (default: 1.0).
    pub spread: f64,
}

impl PriorConfig {
    /// The thresholds in units of the calibrated spread: delta 1 spread, sigma 0.75
    /// spread (the paper's sigma / delta ratio), tau0 and spread from the calibration. The
    /// study's default for the embedded model.
    pub fn in_spreads() -> PriorConfig {
        PriorConfig {
            delta: 1.0,
            sigma: 0.75,
            units: PriorUnits::Spread,
            ..PriorConfig::default()
        }
    }

    /// The scale `delta` and `sigma` are multiplied by to give nats.
    fn scale(&self) -> f64 {
        match self.units {
            PriorUnits::Nats => 1.0,
            PriorUnits::Spread => self.spread,
        }
    }

    /// delta in nats.
    pub fn delta_nats(&self) -> f64 {
        self.delta * self.scale()
    }

    /// sigma in nats.
    pub fn sigma_nats(&self) -> f64 {
        self.sigma * self.scale()
    }

    /// The H_score above which the prior's most probable output is the first mode rather
    /// than no reasoning: the midpoint of their centres, `tau0 + (centre_offset + 1/2) delta`.
    pub fn reasoning_threshold(&self) -> f64 {
        self.tau0 + (self.centre_offset + 0.5) * self.delta_nats()
    }

    /// Checks delta, sigma and spread; the error names the field (`prior.<name>`).
    pub fn validate(&self) -> Result<()> {
        let unit = match self.units {
            PriorUnits::Nats => "nats",
            PriorUnits::Spread => "spreads",
        };
        if !(self.sigma.is_finite() && self.sigma > 0.0) {
            return Err(CoreError::config(
                "prior.sigma",
                format!("must be > 0 {unit}"),
            ));
        }
        if !(self.delta.is_finite() && self.delta >= 0.0) {
            return Err(CoreError::config(
                "prior.delta",
                format!("must be >= 0 {unit}"),
            ));
        }
        if self.units == PriorUnits::Spread && !(self.spread.is_finite() && self.spread > 0.0) {
            return Err(CoreError::config(
                "prior.spread",
                "must be > 0 nats with units = \"spread\" (calibrate first: the calibration \
                 sets it)",
            ));
        }
        Ok(())
    }
}

impl Default for PriorConfig {
    fn default() -> Self {
        PriorConfig {
            tau0: 1.0,
            delta: 0.2,
            sigma: 0.15,
            centre_offset: -0.5,
            units: PriorUnits::Nats,
            spread: 1.0,
        }
    }
}

/// How tau0 is calibrated.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Percentile in [0, 100] of the per-episode maxima of `statistic` (default: 85).
    pub percentile: f64,
    /// Validation episodes run without reasoning (default: 1000).
    pub episodes: usize,
    /// Which per-step value's episode maximum is calibrated (default: the prior's H_score).
    pub statistic: CalibrationStatistic,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            percentile: 85.0,
            episodes: 1000,
            statistic: CalibrationStatistic::default(),
        }
    }
}

/// The per-step value whose per-episode maxima tau0 is a percentile of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CalibrationStatistic {
    /// The value the prior compares with tau0: H_score, the running mean of the step
    /// entropies so far (default), so that tau0 splits episodes by the prior's own input.
    #[default]
    HScore,
    /// The step entropy H_t itself (the literal wording of the paper's calibration). The
    /// running mean never reaches the maxima of single steps, so with this statistic the
    /// prior seldom or never reasons (measured: 0 of 62,339 val_unseen decisions).
    StepEntropy,
}

impl CalibrationStatistic {
    /// The name used in files and flags (`h_score`, `step_entropy`).
    pub fn name(self) -> &'static str {
        match self {
            CalibrationStatistic::HScore => "h_score",
            CalibrationStatistic::StepEntropy => "step_entropy",
        }
    }
}

/// Shape of the lambda annealing curve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScheduleKind {
    /// `start + (end - start) s` (default).
    #[default]
    Linear,
    /// `end + (start - end) (1 + cos(pi s)) / 2`.
    Cosine,
    /// `end + (start - end) (exp(-rate s) - exp(-rate)) / (1 - exp(-rate))`.
    Exponential,
    /// Always `fixed` (ablations).
    Fixed,
}

/// The lambda schedule of Eq. 9 (`s` = training progress in [0, 1]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScheduleConfig {
    /// Curve shape (default: linear).
    pub kind: ScheduleKind,
    /// lambda at the first iteration (default: 1.0).
    pub start: f64,
    /// lambda from the end of annealing on (default: 0.0).
    pub end: f64,
    /// Iterations over which lambda anneals; `None` = the whole run (default: None).
    pub anneal_iterations: Option<usize>,
    /// Rate of the exponential curve, > 0 (default: 5.0).
    pub rate: f64,
    /// lambda of the `fixed` kind, in [0, 1] (default: 1.0).
    pub fixed: f64,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        ScheduleConfig {
            kind: ScheduleKind::Linear,
            start: 1.0,
            end: 0.0,
            anneal_iterations: None,
            rate: 5.0,
            fixed: 1.0,
        }
    }
}

/// What L_t counts in the reasoning cost (the paper leaves it open).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LengthBasis {
    /// L_t = reasoning tokens of this rollout up to and including step t, charged only at
    /// steps that reason: a rollout pays once it has out-spent the most frugal successful
    /// rollout of its group (default).
    #[default]
    Cumulative,
    /// L_t = reasoning tokens of the call at step t alone (the most literal reading; with
    /// per-call lengths below the group's shortest total, the cost is then usually 0).
    Step,
}

/// L_shortest_success when no rollout of the group succeeded (the paper leaves it open).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoSuccessRule {
    /// Use the shortest total reasoning length among all rollouts of the group (default).
    #[default]
    ShortestAny,
    /// Use 0: every reasoning token counts against the window.
    Zero,
    /// No reasoning cost for that group.
    NoCost,
}

/// The reference length `L_ref` the reasoning cost of Eq. 11 is measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CostReference {
    /// The paper's `L_shortest_success` of the rollout's group (then [`NoSuccessRule`]):
    /// only reasoning beyond the group's most frugal successful rollout costs (default).
    /// When every rollout of a group reasons alike, nothing costs, so this gives no pressure
    /// against reasoning a policy has converged to (measured: the full-size study's UAR block
    /// drifted to summary at every decision).
    #[default]
    GroupShortestSuccess,
    /// 0: every reasoning token counts against the window, whatever the group did (an
    /// absolute budget of `l_window` tokens per episode under the cumulative basis).
    Zero,
}

/// Rewards and returns (Eq. 10-12).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Discount beta per env step (default: 0.99).
    pub beta: f64,
    /// Weight w of the reasoning cost (default: 1.0).
    pub cost_weight: f64,
    /// L_window, tokens: length over which the cost ramps from 0 to 1, > 0 (default: 100).
    pub l_window: f64,
    /// What L_t counts (default: cumulative).
    pub length_basis: LengthBasis,
    /// Reference length when no rollout succeeded (default: shortest_any).
    pub no_success: NoSuccessRule,
    /// What `L_ref` is (default: group_shortest_success, the paper's).
    pub reference: CostReference,
    /// Bonus added to the last step's reward on success (default: 0.0, as in the paper).
    pub success_bonus: f64,
    /// Success radius, metres: STOP with distance below it succeeds (default: 3.0).
    pub success_distance: f64,
    /// eps added to the group std when normalising returns (default: 1e-8).
    pub advantage_eps: f64,
    /// Metres of progress one reasoning call costs, charged at the step of the call on top
    /// of the token cost (default: 0.0, the paper's token cost alone). A cost in the units
    /// of the reward's progress, whatever the text's length: the dial that moves a trained
    /// block along the SR-versus-calls frontier.
    pub call_cost: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig {
            beta: 0.99,
            cost_weight: 1.0,
            l_window: 100.0,
            length_basis: LengthBasis::Cumulative,
            no_success: NoSuccessRule::ShortestAny,
            reference: CostReference::GroupShortestSuccess,
            success_bonus: 0.0,
            success_distance: 3.0,
            advantage_eps: 1e-8,
            call_cost: 0.0,
        }
    }
}

/// How a mode is picked from p_final outside training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// The most probable output, ties to the lowest index (default; deterministic).
    #[default]
    Argmax,
    /// Sample from p_final with the episode RNG.
    Sample,
}

/// Which trigger policy decides when to reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TriggerKind {
    /// Never reason.
    None,
    /// Reason at every decision step (mode uniform over the enabled ones).
    Always,
    /// Reason every `interval` decision steps, starting at the first.
    Interval,
    /// Reason with probability `random_rate` (mode uniform over the enabled ones).
    Random,
    /// p_final = p_prior (lambda = 1, "w/o RL").
    PriorOnly,
    /// p_final = pi_sel (lambda = 0, "w/o HP").
    LearnedOnly,
    /// The full AdaNav schedule: lambda from the schedule (default).
    #[default]
    AdaNav,
}

/// The trigger policy and how it selects.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TriggerConfig {
    /// The policy (default: ada_nav).
    pub kind: TriggerKind,
    /// Interval of the `interval` kind, decision steps, >= 1 (default: 5).
    pub interval: u32,
    /// Bernoulli rate of the `random` kind, in [0, 1] (default: 0.2; set it to the rate
    /// AdaNav reached to match it).
    pub random_rate: f64,
    /// Selection outside training (default: argmax).
    pub selection: Selection,
}

impl Default for TriggerConfig {
    fn default() -> Self {
        TriggerConfig {
            kind: TriggerKind::AdaNav,
            interval: 5,
            random_rate: 0.2,
            selection: Selection::Argmax,
        }
    }
}

/// The batched agent loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// Safety cap on env steps per episode, on top of the env's own (default: 500).
    pub max_steps: u32,
    /// Point value of a top-k entropy bracket (default: lower).
    pub entropy_bound: EntropyBound,
    /// Primitive taken when an action text parses to nothing (default: STOP, so an
    /// unparseable output never moves the agent).
    pub parse_fallback: Action,
    /// Entropy history features.
    pub history: HistoryConfig,
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            max_steps: 500,
            entropy_bound: EntropyBound::Lower,
            parse_fallback: Action::Stop,
            history: HistoryConfig::default(),
        }
    }
}

/// The UAR block's initialisation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UarConfig {
    /// Std of the normal initialisation of all weights and the bias; 0 = zeros, which
    /// makes pi_sel uniform at the start (default: 0.0).
    pub init_std: f64,
    /// Initial bias of every reasoning output against "none", in logits (default: 0.0;
    /// not the paper's). A negative value starts pi_sel sparse (-3: about one call in 20
    /// decisions), so that training rollouts explore the few-calls regime a budget
    /// operates in rather than reasoning at half the decisions, where a summary already
    /// in context leaves another call little to add.
    pub reason_bias: f64,
}

impl Default for UarConfig {
    fn default() -> Self {
        UarConfig {
            init_std: 0.0,
            reason_bias: 0.0,
        }
    }
}

/// Where a decision's learning signal comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Credit {
    /// The paper's: one group-normalised advantage per rollout, shared by all its
    /// decisions (default).
    #[default]
    Group,
    /// Counterfactual credit per decision: sampled decisions of each rollout are replayed
    /// both ways (reason / not) with the same seeds, and the difference of the two
    /// returns is that decision's advantage ([`BranchConfig`]; not the paper's).
    Branch,
}

/// How the branch credit's advantages train the block.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BranchLoss {
    /// Fit the logit margin `p_mode(m) - p_mode(none)` to the decisions' advantages by
    /// ridge regression over the buffer, in closed form on standardised inputs: the block
    /// learns the value of reasoning at a state, so argmax reasons where it is positive and
    /// a threshold ranks states by it. It cannot saturate the way a softmax policy
    /// gradient does, and unlike gradient steps it reaches margins of tens of logits at
    /// once (default).
    #[default]
    Ridge,
    /// `-A (pi_sel(m) - pi_sel(none))`: the policy gradient with both actions' values
    /// known (its gradient vanishes once pi_sel saturates).
    PolicyGradient,
}

/// What a branch's two replays do after the branched decision.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Continuation {
    /// Never reason again: the advantage is the value of this one call given the calls
    /// before it, the quantity a budget spends greedily (default). A summary stays in
    /// context, so a continuation that reasons soon after would hide most of a call's
    /// value.
    #[default]
    None,
    /// The argmax of p_final at the iteration's lambda (policy evaluation of the current
    /// trigger).
    Policy,
}

/// Settings of [`Credit::Branch`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BranchConfig {
    /// Decisions branched per rollout, drawn uniformly without replacement (default: 4).
    pub decisions_per_rollout: usize,
    /// How the advantages train the block (default: ridge).
    pub loss: BranchLoss,
    /// The regression's target scale: logits of margin per metre of advantage (default:
    /// 10). The margin sets pi_sel, which the training rollouts sample: at 10, a call
    /// that loses its 0.2 m cost has pi_sel(reason) ~ 0.12 and one that gains 0.5 m ~ 0.99,
    /// so exploration concentrates where reasoning is worth its cost.
    pub logits_per_metre: f64,
    /// Iterations whose branched decisions each step fits (default: 8): the newest and the
    /// seven before it.
    pub buffer_iterations: usize,
    /// AdamW steps per iteration over the buffer with the policy-gradient loss
    /// (default: 4).
    pub steps_per_iteration: usize,
    /// Ridge penalty per row on standardised inputs (default: 0.1).
    pub ridge: f64,
    /// What the replays do after the branched decision (default: none).
    pub continuation: Continuation,
    /// Fit the ridge on the history features only, leaving the observation and
    /// instruction weights at zero (default: false, all inputs). With a few thousand
    /// branches, 2 x 96 pooled features fit noise.
    pub history_only: bool,
}

impl Default for BranchConfig {
    fn default() -> Self {
        BranchConfig {
            decisions_per_rollout: 4,
            loss: BranchLoss::Ridge,
            logits_per_metre: 10.0,
            buffer_iterations: 8,
            steps_per_iteration: 4,
            ridge: 0.1,
            continuation: Continuation::None,
            history_only: false,
        }
    }
}

/// Heuristic-to-RL training (Algorithm 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Root seed of every RNG (default: 0).
    pub seed: u64,
    /// Training iterations (policy-gradient steps) (default: 200).
    pub iterations: usize,
    /// Training episodes per iteration (default: 1).
    pub episodes_per_iteration: usize,
    /// Rollouts per episode G, >= 2 for non-zero advantages (default: 5).
    pub group_size: usize,
    /// AdamW learning rate (default: 0.01).
    pub lr: f64,
    /// AdamW beta1 (default: 0.9).
    pub adam_beta1: f64,
    /// AdamW beta2 (default: 0.999).
    pub adam_beta2: f64,
    /// AdamW eps (default: 1e-8).
    pub adam_eps: f64,
    /// AdamW decoupled weight decay (default: 0.0).
    pub weight_decay: f64,
    /// Checkpoint every this many iterations; 0 = only at the end (default: 10).
    pub checkpoint_every: usize,
    /// Trigger used in training rollouts: `ada_nav` (scheduled lambda) or `learned_only`
    /// (lambda 0) (default: ada_nav).
    pub trigger: TriggerKind,
    /// Enabled reasoning modes (default: all).
    pub modes: ModeSetKind,
    /// Uncertainty prior.
    pub prior: PriorConfig,
    /// Lambda schedule.
    pub schedule: ScheduleConfig,
    /// Rewards.
    pub reward: RewardConfig,
    /// Agent loop.
    pub agent: AgentConfig,
    /// UAR initialisation.
    pub uar: UarConfig,
    /// Weight of the entropy of pi_sel, summed over each rollout's decisions and averaged over
    /// rollouts like the policy-gradient term, subtracted from the loss (an exploration
    /// bonus the paper does not use; default 0). Without it a sum of
    /// per-decision log-probabilities times one advantage per rollout can collapse pi_sel
    /// onto one output, after which a greedy base model's rollouts are identical and every
    /// advantage is zero for good.
    pub entropy_coef: f64,
    /// Where the decisions' learning signal comes from (default: group, the paper's).
    pub credit: Credit,
    /// Settings of the branch credit.
    pub branch: BranchConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            seed: 0,
            iterations: 200,
            episodes_per_iteration: 1,
            group_size: 5,
            lr: 0.01,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            weight_decay: 0.0,
            checkpoint_every: 10,
            trigger: TriggerKind::AdaNav,
            modes: ModeSetKind::All,
            prior: PriorConfig::default(),
            schedule: ScheduleConfig::default(),
            reward: RewardConfig::default(),
            agent: AgentConfig::default(),
            uar: UarConfig::default(),
            entropy_coef: 0.0,
            credit: Credit::Group,
            branch: BranchConfig::default(),
        }
    }
}

impl TrainConfig {
    /// Checks the values the trainer relies on; the error names the field.
    pub fn validate(&self) -> Result<()> {
        if self.group_size < 1 {
            return Err(CoreError::config("train.group_size", "must be at least 1"));
        }
        if self.group_size == 1 && self.entropy_coef == 0.0 && self.credit == Credit::Group {
            // Advantages are normalised within each episode's group, so a group of one has
            // advantage 0 and only the entropy bonus moves pi_sel.
            return Err(CoreError::config(
                "train.group_size",
                "1 with entropy_coef = 0 trains nothing (a group of one rollout has advantage 0): \
                 use group_size >= 2 (the paper's G = 5)",
            ));
        }
        if self.episodes_per_iteration < 1 {
            return Err(CoreError::config(
                "train.episodes_per_iteration",
                "must be at least 1",
            ));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(CoreError::config("train.lr", "must be a positive number"));
        }
        if !matches!(self.trigger, TriggerKind::AdaNav | TriggerKind::LearnedOnly) {
            return Err(CoreError::config(
                "train.trigger",
                "only `ada_nav` and `learned_only` have trainable parameters",
            ));
        }
        if self.reward.l_window.is_nan() || self.reward.l_window <= 0.0 {
            return Err(CoreError::config(
                "train.reward.l_window",
                "must be > 0 tokens",
            ));
        }
        if !(self.reward.call_cost.is_finite() && self.reward.call_cost >= 0.0) {
            return Err(CoreError::config(
                "train.reward.call_cost",
                "must be a number >= 0 (metres of progress per reasoning call)",
            ));
        }
        if self.credit == Credit::Branch {
            if self.branch.decisions_per_rollout < 1 {
                return Err(CoreError::config(
                    "train.branch.decisions_per_rollout",
                    "must be at least 1 with credit = \"branch\"",
                ));
            }
            if self.branch.buffer_iterations < 1 || self.branch.steps_per_iteration < 1 {
                return Err(CoreError::config(
                    "train.branch",
                    "buffer_iterations and steps_per_iteration must be at least 1",
                ));
            }
            if !(self.branch.ridge.is_finite() && self.branch.ridge > 0.0) {
                return Err(CoreError::config(
                    "train.branch.ridge",
                    "must be a number > 0",
                ));
            }
            if !(self.branch.logits_per_metre.is_finite() && self.branch.logits_per_metre > 0.0) {
                return Err(CoreError::config(
                    "train.branch.logits_per_metre",
                    "must be a number > 0",
                ));
            }
            if self.reward.reference != CostReference::Zero {
                // Two replays are no group: the paper's group reference has no meaning.
                return Err(CoreError::config(
                    "train.reward.reference",
                    "credit = \"branch\" compares two replays, not a group: set \
                     reference = \"zero\"",
                ));
            }
        }
        self.prior.validate()?;
        if !(self.entropy_coef.is_finite() && self.entropy_coef >= 0.0) {
            return Err(CoreError::config(
                "train.entropy_coef",
                "must be a number >= 0 (0 = no entropy bonus, the paper's loss)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn misspelt_keys_are_errors_naming_them() {
        for text in [
            r#"{"entropy_coeff": 0.1}"#,
            r#"{"reward": {"refrence": "zero"}}"#,
            r#"{"prior": {"sigm": 0.1}}"#,
        ] {
            let e = serde_json::from_str::<TrainConfig>(text)
                .unwrap_err()
                .to_string();
            assert!(e.contains("unknown field"), "{text}: {e}");
        }
    }

    #[test]
    fn defaults_round_trip_and_partial_files() {
        let c = TrainConfig::default();
        let s = serde_json::to_string(&c).unwrap();
        let back: TrainConfig = serde_json::from_str(&s).unwrap();
        assert_eq!(back, c);
        let partial: TrainConfig =
            serde_json::from_str(r#"{"group_size": 3, "reward": {"beta": 0.9}}"#).unwrap();
        assert_eq!(partial.group_size, 3);
        assert_eq!(partial.reward.beta, 0.9);
        assert_eq!(partial.reward.l_window, 100.0);
        assert!(c.validate().is_ok());
        let bad = TrainConfig {
            trigger: TriggerKind::Always,
            ..TrainConfig::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("train.trigger"));
    }

    #[test]
    fn a_group_of_one_needs_the_entropy_bonus() {
        let one = TrainConfig {
            group_size: 1,
            ..TrainConfig::default()
        };
        let e = one.validate().unwrap_err().to_string();
        assert!(
            e.contains("train.group_size") && e.contains("trains nothing"),
            "{e}"
        );
        let with_bonus = TrainConfig {
            entropy_coef: 0.05,
            ..one
        };
        assert!(with_bonus.validate().is_ok());
    }
}
