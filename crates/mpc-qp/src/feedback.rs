//! Feedback between solves: the stored plan's command corrected by the first-move gain of the
//! plan's own unconstrained problem on the deviation of the current lifted state from the
//! state the plan predicted for this step (the ancillary feedback of tube MPC around a
//! nominal plan).
//!
//! Why this gain. The condensed problem of horizon `n` is `U' H_n U + 2 g' U` with
//! `g = Theta_n' Qbar_n (F_n z + D - Y_r) - Rbar U_r - [S u'(k-1); 0]` (see
//! [`crate::CondensedQp`]): its unconstrained minimiser `U = -H_n^-1 g` is affine in the lifted
//! state `z` and the previous input `u'(k-1)`, and `H_n` does not depend on either (the
//! bilinear terms are frozen at the nominal input, [`crate::Prediction`]), so the gains
//! `dU_0/dz = -[H_n^-1 Theta_n' Qbar_n F_n]_(first m rows)` and
//! `dU_0/du'(k-1) = [H_n^-1 [S; 0]]_(first m rows)` are computed once per horizon when the
//! planner is built. At step `i` of a plan of horizon `N` the rest of the plan,
//! `u*(i..N-1)`, minimises the problem of horizon `N - i` from the predicted state `z*_i` and
//! the planned previous input `u*(i-1)` (Bellman's principle: the cost of eq. (33) is a sum
//! over steps with `P` on the same last step). With the remaining horizon's gains the
//! corrected command `u*(i) + K_(N-i) (z - z*_i) + K^u_(N-i) (u'(i-1) - u*(i-1))` is therefore
//! exactly the first move of a fresh unconstrained solve of the plan's remaining problem from
//! the current state, for any reference, while no constraint is active; the gain of the full
//! horizon `N` would not be, because `u*(i)` is not the first move of a horizon-`N` problem.
//!
//! That holds while no constraint of the remaining problem is active. Where the plan has an
//! active input or rate row at step `i` or later, the unconstrained gain would steer as if
//! the moves held at their bounds could still follow (from a start far off the path it made
//! the event-triggered controllers diverge), so the stored command is applied as it was
//! solved; [`crate::BetweenSolvesMode::FeedbackAlways`] corrects there too.
//!
//! The disturbance part `D` of the free response (`i d`, a state estimate's offsets) enters
//! the minimiser affinely as well: the correction adds `dU_0/dD (D_now - D_plan)`, the fresh
//! solve's disturbance part against the plan's for the remaining steps, so that a drift the
//! plan already predicted is not corrected a second time.
//!
//! `z*_i` is advanced one model step per control step with the plan's own inputs (the nominal
//! trajectory of tube MPC), not with the commands applied: the deviation must be what the
//! feedback has not corrected yet; advanced with the applied commands it would leave out the
//! corrections' own effect and count them again at every step.

use crate::config::CheckedWeights;
use crate::error::MpcError;
use crate::prediction::Prediction;
use faer::linalg::solvers::Solve;
use faer::{Mat, MatRef, Side};
use tracking_core::{
    BetweenSolves, Command, FrameEntry, FrameMap, InputBounds, InputTransform, LiftedModel,
    LiftedState, Pose, wrap_angle,
};

/// Model-input dimension (`u' = transform(v, delta)`).
const N_IN: usize = 2;

/// The first-move gains of the unconstrained problem of one horizon.
#[derive(Debug, Clone)]
struct FirstMoveGain {
    /// `dU_0/dz`, row-major `m x n_lift`.
    state: Vec<f64>,
    /// `dU_0/du'(k-1)`, row-major `m x m` (zero without a rate weight).
    previous_input: [f64; N_IN * N_IN],
    /// `dU_0/dD`, the free response's disturbance part, row-major `m x n_out n`.
    offsets: Vec<f64>,
}

/// What the feedback keeps of the last successful solve.
#[derive(Debug, Clone, Default)]
struct SolvedPlan {
    /// The frame the plan was solved in (the lift's).
    frame: Option<Pose>,
    /// The QP's model inputs `U*`, `m N`.
    inputs: Vec<f64>,
    /// The plan's physical commands, to recognise the plan the controller applies.
    commands: Vec<Command>,
    /// The lifted state the plan started from, `z*_0`.
    initial: Vec<f64>,
    /// The disturbance part `D` of the plan's free response, `n_out N`, in its frame.
    offsets: Vec<f64>,
    /// `z*_index`, the plan's predicted lifted state at step `index`.
    nominal: Vec<f64>,
    index: usize,
    /// The last step of the plan with an active input or rate row (`None`: none).
    constrained_through: Option<usize>,
}

/// The feedback between solves of a [`crate::LiftedMpc`]: gains per horizon, the frozen model
/// it advances the plan's state with, and the last plan. Allocates nothing per step.
pub(crate) struct PlanFeedback {
    n_lift: usize,
    /// Whether the correction is made where the plan has active rows too
    /// ([`crate::BetweenSolvesMode::FeedbackAlways`]).
    always: bool,
    /// Gain of horizon `n` at `n - 1`.
    gains: Vec<FirstMoveGain>,
    /// `A_eff = A + sum_i u'_nom,i N_i`, row-major `n_lift x n_lift`.
    state_matrix: Vec<f64>,
    /// `B`, row-major `n_lift x m`.
    input_matrix: Vec<f64>,
    frame_map: Option<FrameMap>,
    /// Lifted coordinates that are angles, with their scale: their deviation is wrapped.
    angles: Vec<(usize, f64)>,
    plan: SolvedPlan,
    /// Whether `plan` holds a solve.
    remembered: bool,
    lifted: LiftedState,
    deviation: Vec<f64>,
    next: Vec<f64>,
}

impl std::fmt::Debug for PlanFeedback {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlanFeedback")
            .field("n_lift", &self.n_lift)
            .field("horizons", &self.gains.len())
            .finish_non_exhaustive()
    }
}

/// Row-major copy of a matrix.
fn row_major(m: MatRef<'_, f64>) -> Vec<f64> {
    (0..m.nrows())
        .flat_map(|r| (0..m.ncols()).map(move |c| m[(r, c)]))
        .collect()
}

/// The gains of horizon `n` from its Hessian `H_n` (the QP's, `U' H U`).
fn first_move_gain(
    prediction: &Prediction,
    weights: &CheckedWeights,
    hessian: MatRef<'_, f64>,
    n: usize,
) -> Result<FirstMoveGain, MpcError> {
    let n_out = prediction.output_dim();
    let theta = prediction.theta(n);
    let free = prediction.free_response(n);
    let n_lift = free.ncols();
    let output_weight = |block: usize| {
        if block + 1 == n {
            &weights.p
        } else {
            &weights.q
        }
    };
    let stacked_weight = Mat::from_fn(n_out * n, n_out * n, |r, c| {
        if r / n_out == c / n_out {
            output_weight(r / n_out)[(r % n_out, c % n_out)]
        } else {
            0.0
        }
    });
    let weighted_theta = theta.transpose() * stacked_weight.as_ref();
    let weighted_free = &weighted_theta * free;
    let mut rhs = Mat::<f64>::zeros(N_IN * n, n_lift + N_IN + n_out * n);
    rhs.as_mut()
        .submatrix_mut(0, 0, N_IN * n, n_lift)
        .copy_from(&weighted_free);
    rhs.as_mut()
        .submatrix_mut(0, n_lift + N_IN, N_IN * n, n_out * n)
        .copy_from(&weighted_theta);
    if let Some(rate) = &weights.rate {
        rhs.as_mut()
            .submatrix_mut(0, n_lift, N_IN, N_IN)
            .copy_from(rate);
    }
    let llt = hessian
        .llt(Side::Lower)
        .map_err(|_| MpcError::NotPositiveDefinite {
            what: "condensed Hessian H",
            required: "definite",
            min_eigenvalue: f64::NAN,
        })?;
    let solved = llt.solve(rhs.as_ref());
    let state = (0..N_IN)
        .flat_map(|r| (0..n_lift).map(move |c| (r, c)))
        .map(|(r, c)| -solved[(r, c)])
        .collect();
    let previous_input = std::array::from_fn(|k| solved[(k / N_IN, n_lift + k % N_IN)]);
    let offsets = (0..N_IN)
        .flat_map(|r| (0..n_out * n).map(move |c| (r, c)))
        .map(|(r, c)| -solved[(r, n_lift + N_IN + c)])
        .collect();
    Ok(FirstMoveGain {
        state,
        previous_input,
        offsets,
    })
}

impl PlanFeedback {
    /// The feedback for `model` with the planner's prediction (bilinear terms frozen at
    /// `nominal_input`) and weights; `hessians[n - 1]` is the Hessian of horizon `n`;
    /// `always`: correct where the plan has active rows too.
    ///
    /// # Errors
    /// [`MpcError::NotPositiveDefinite`] for a Hessian without a Cholesky factor.
    pub(crate) fn new(
        model: &dyn LiftedModel,
        nominal_input: &[f64; N_IN],
        prediction: &Prediction,
        weights: &CheckedWeights,
        hessians: &[MatRef<'_, f64>],
        always: bool,
    ) -> Result<Self, MpcError> {
        let gains = hessians
            .iter()
            .enumerate()
            .map(|(index, hessian)| first_move_gain(prediction, weights, *hessian, index + 1))
            .collect::<Result<Vec<_>, _>>()?;
        let mut state_matrix = model.a().to_owned();
        for (term, &weight) in model.bilinear().iter().zip(nominal_input) {
            state_matrix += weight * term;
        }
        let n_lift = state_matrix.nrows();
        // A model that says nothing of its frames gets no map: the feedback then only runs
        // when the plan and the current lift share a frame (both world-frame).
        let frame_map = model.frame_map().ok().flatten();
        let angles = frame_map.as_ref().map_or_else(Vec::new, |map| {
            map.entries()
                .iter()
                .filter_map(|entry| match *entry {
                    FrameEntry::Angle { index, scale } => Some((index, scale)),
                    _ => None,
                })
                .collect()
        });
        let horizon = hessians.len();
        let plan = SolvedPlan {
            inputs: Vec::with_capacity(N_IN * horizon),
            commands: Vec::with_capacity(horizon),
            initial: Vec::with_capacity(n_lift),
            offsets: Vec::with_capacity(3 * horizon),
            nominal: Vec::with_capacity(n_lift),
            ..SolvedPlan::default()
        };
        Ok(Self {
            n_lift,
            always,
            gains,
            state_matrix: row_major(state_matrix.as_ref()),
            input_matrix: row_major(model.b()),
            frame_map,
            angles,
            plan,
            remembered: false,
            lifted: LiftedState {
                z: Vec::with_capacity(n_lift),
                frame: None,
            },
            deviation: vec![0.0; n_lift],
            next: vec![0.0; n_lift],
        })
    }

    /// Keeps the plan just solved: its frame, start state `initial`, the disturbance part of
    /// its free response `offsets`, model inputs and commands, and the last step with an
    /// active input or rate row.
    pub(crate) fn remember(
        &mut self,
        frame: Option<Pose>,
        initial: &[f64],
        offsets: &[f64],
        inputs: &[f64],
        commands: &[Command],
        constrained_through: Option<usize>,
    ) {
        let plan = &mut self.plan;
        plan.constrained_through = constrained_through;
        plan.frame = frame;
        plan.offsets.clear();
        plan.offsets.extend_from_slice(offsets);
        plan.initial.clear();
        plan.initial.extend_from_slice(initial);
        plan.nominal.clear();
        plan.nominal.extend_from_slice(initial);
        plan.index = 0;
        plan.inputs.clear();
        plan.inputs.extend_from_slice(inputs);
        plan.commands.clear();
        plan.commands.extend_from_slice(commands);
        self.remembered = initial.len() == self.n_lift;
    }

    /// Advances the plan's predicted state to step `index` with the plan's inputs.
    fn advance_nominal(&mut self, index: usize) {
        let plan = &mut self.plan;
        if index < plan.index {
            plan.nominal.copy_from_slice(&plan.initial);
            plan.index = 0;
        }
        let n = self.n_lift;
        while plan.index < index {
            let u = &plan.inputs[N_IN * plan.index..N_IN * (plan.index + 1)];
            for (r, next) in self.next.iter_mut().enumerate() {
                let a_row = &self.state_matrix[r * n..(r + 1) * n];
                let b_row = &self.input_matrix[r * N_IN..(r + 1) * N_IN];
                *next = a_row
                    .iter()
                    .zip(&plan.nominal)
                    .map(|(a, z)| a * z)
                    .sum::<f64>()
                    + b_row.iter().zip(u).map(|(b, u)| b * u).sum::<f64>();
            }
            plan.nominal.copy_from_slice(&self.next);
            plan.index += 1;
        }
    }

    /// The current lifted state (the estimate's, else the lift of the window) minus the
    /// plan's prediction for step `index`, in the plan's frame, into `self.deviation`;
    /// `None` when it cannot be formed (lift failure, frames that cannot be related).
    fn deviation(&mut self, model: &dyn LiftedModel, request: &BetweenSolves<'_>) -> Option<()> {
        let lifted = match request.estimate {
            Some(estimate) => estimate.lifted,
            None => {
                model.lift_into(request.window, &mut self.lifted).ok()?;
                &self.lifted
            }
        };
        if lifted.z.len() != self.n_lift {
            return None;
        }
        self.deviation.copy_from_slice(&lifted.z);
        match (self.plan.frame, lifted.frame) {
            (Some(plan_frame), Some(current_frame)) => {
                let map = self.frame_map.as_ref()?;
                let mut motion = plan_frame.to_frame(current_frame);
                motion.yaw = wrap_angle(motion.yaw);
                map.apply(motion, &mut self.deviation).ok()?;
            }
            (None, None) => {}
            _ => return None,
        }
        self.advance_nominal(request.index);
        for (d, z) in self.deviation.iter_mut().zip(&self.plan.nominal) {
            *d -= z;
        }
        for &(index, scale) in &self.angles {
            self.deviation[index] = wrap_angle(self.deviation[index] * scale) / scale;
        }
        self.deviation.iter().all(|d| d.is_finite()).then_some(())
    }

    /// The corrected command for step `request.index` of the remembered plan, or `None` when
    /// the request is not about it (another plan, an index outside it) or no deviation can
    /// be formed.
    pub(crate) fn command(
        &mut self,
        model: &dyn LiftedModel,
        transform: InputTransform,
        bounds: &InputBounds,
        drift_response: Option<&[f64]>,
        request: &BetweenSolves<'_>,
    ) -> Option<Command> {
        let horizon = self.plan.commands.len();
        let index = request.index;
        if !self.remembered
            || index == 0
            || index >= horizon
            || request.planned != self.plan.commands.as_slice()
            || (!self.always
                && self
                    .plan
                    .constrained_through
                    .is_some_and(|step| step >= index))
        {
            return None;
        }
        self.deviation(model, request)?;
        let gain = &self.gains[horizon - index - 1];
        let inputs = &self.plan.inputs;
        let applied = transform.forward(bounds.clamp(request.previous_command));
        let planned_previous = &inputs[N_IN * (index - 1)..N_IN * index];
        let n = self.n_lift;
        let input: [f64; N_IN] = std::array::from_fn(|r| {
            let state_term: f64 = gain.state[r * n..(r + 1) * n]
                .iter()
                .zip(&self.deviation)
                .map(|(k, d)| k * d)
                .sum();
            let input_term: f64 = (0..N_IN)
                .map(|c| gain.previous_input[r * N_IN + c] * (applied[c] - planned_previous[c]))
                .sum();
            inputs[N_IN * index + r] + state_term + input_term
        });
        let offset_term = self.offset_term(gain, request, drift_response, horizon - index)?;
        let input: [f64; N_IN] = std::array::from_fn(|r| input[r] + offset_term[r]);
        Some(transform.inverse(&input))
    }

    /// `dU_0/dD (D_now - D_plan)`: the change of the first move from the disturbance part of a
    /// fresh solve of `n` steps at step `request.index` (the request's disturbance and the
    /// estimate's offsets, moved into the plan's frame) against the plan's own for those
    /// steps. Without it a drift the plan already predicted (`i d`) would be corrected again.
    fn offset_term(
        &self,
        gain: &FirstMoveGain,
        request: &BetweenSolves<'_>,
        drift_response: Option<&[f64]>,
        n: usize,
    ) -> Option<[f64; N_IN]> {
        let index = request.index;
        let current_frame = request.estimate.and_then(|e| e.lifted.frame);
        let (disturbance, estimate_offsets): ([f64; 3], &[f64]) = (
            match request.disturbance {
                Some(&[dx, dy, dyaw]) => match self.plan.frame {
                    Some(origin) => {
                        let (dx, dy) = origin.rotate_into(dx, dy);
                        [dx, dy, dyaw]
                    }
                    None => [dx, dy, dyaw],
                },
                Some(_) => return None,
                None => [0.0; 3],
            },
            request.estimate.map_or(&[][..], |e| e.output_offsets),
        );
        // The estimate's offsets are in the frame of its lift: rotate them into the plan's.
        let turn = match (current_frame, self.plan.frame) {
            (Some(now), Some(plan)) => wrap_angle(now.yaw - plan.yaw),
            _ => 0.0,
        };
        let (sin, cos) = turn.sin_cos();
        let estimate_offset = |r: usize| -> f64 {
            let at = |k: usize| estimate_offsets.get(k).copied().unwrap_or(0.0);
            let base = r - r % 3;
            match r % 3 {
                0 => cos * at(base) - sin * at(base + 1),
                1 => sin * at(base) + cos * at(base + 1),
                _ => at(r),
            }
        };
        let plan_offsets = self.plan.offsets.get(3 * index..3 * (index + n))?;
        let mut term = [0.0; N_IN];
        for (r, planned) in plan_offsets.iter().enumerate() {
            let change = crate::planner::disturbance_offset(r, disturbance, drift_response, &[])
                + estimate_offset(r)
                - planned;
            for (k, value) in term.iter_mut().enumerate() {
                *value += gain.offsets[k * 3 * n + r] * change;
            }
        }
        Some(term)
    }
}
