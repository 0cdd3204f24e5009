//! The feedback between solves of `LiftedMpc` against numbers from outside the planner: the
//! first-move gain of the finite-horizon LQR problem by the Riccati recursion, the first move
//! of a fresh solve of the plan's remaining problem from a perturbed state, a closed loop on
//! the exact model without noise (no correction at all), and no correction up to the plan's
//! last step at an input or rate bound.

use crate::support;

use faer::Mat;
use faer::linalg::solvers::DenseSolveCore;
use mpc_qp::{BetweenSolvesMode, LiftedMpc, MpcConfig, MpcError, Weight};
use std::sync::Arc;
use support::{Lifting, MatrixModel, kinematic_linearisation, loose_bounds, simulate};
use tracking_core::{
    BetweenSolves, Command, ControlContext, Controller, FrameMap, Plan, PlanRequest, Planner, Pose,
    RecedingHorizon, ReferenceSample, ScheduleContext, ScheduleDecision, SolveInfo, SolveReason,
    SolveSchedule, Window,
};

fn config(horizon: usize, mode: BetweenSolvesMode) -> MpcConfig {
    MpcConfig {
        terminal_radius: None,
        max_horizon: horizon,
        bounds: loose_bounds(),
        between_solves: mode,
        ..MpcConfig::default()
    }
}

fn kinematic(lifting: Lifting) -> MatrixModel {
    kinematic_linearisation(5.0, 2.6, 0.1, lifting)
}

/// A curved reference (time-varying in every component), from the origin heading `+x`.
fn curved_reference(samples: usize) -> Vec<ReferenceSample> {
    (0..samples)
        .map(|i| {
            let t = 0.1 * i as f64;
            ReferenceSample {
                t,
                pose: Pose::new(5.0 * t, 0.3 * t * t, 0.12 * t),
                command: Command::new(5.0 + 0.2 * t, 0.02 * t),
                curvature: 0.0,
            }
        })
        .collect()
}

fn solve(
    planner: &mut LiftedMpc,
    pose: Pose,
    reference: &[ReferenceSample],
    horizon: usize,
    previous: Command,
) -> Plan {
    solve_with_disturbance(planner, pose, reference, horizon, previous, None)
}

/// A plan from the single-sample window at `pose`, predicting with `disturbance` when given.
fn solve_with_disturbance(
    planner: &mut LiftedMpc,
    pose: Pose,
    reference: &[ReferenceSample],
    horizon: usize,
    previous: Command,
    disturbance: Option<&[f64]>,
) -> Plan {
    let outputs = vec![pose.to_array().to_vec()];
    planner
        .solve(&PlanRequest {
            window: Window {
                outputs: &outputs,
                inputs: &[],
            },
            reference,
            horizon,
            previous_command: previous,
            disturbance,
            estimate: None,
        })
        .expect("plan")
}

fn between(
    planner: &mut LiftedMpc,
    pose: Pose,
    index: usize,
    planned: &[Command],
    previous: Command,
) -> Option<Command> {
    between_with_disturbance(planner, pose, index, planned, previous, None)
}

/// The command at step `index` of `planned` from the single-sample window at `pose`, with
/// the disturbance estimate `disturbance` of that step when given.
fn between_with_disturbance(
    planner: &mut LiftedMpc,
    pose: Pose,
    index: usize,
    planned: &[Command],
    previous: Command,
    disturbance: Option<&[f64]>,
) -> Option<Command> {
    let outputs = vec![pose.to_array().to_vec()];
    planner.between_solves(&BetweenSolves {
        index,
        window: Window {
            outputs: &outputs,
            inputs: &[],
        },
        estimate: None,
        disturbance,
        planned,
        previous_command: previous,
    })
}

/// The first-move gain of `min sum_{i=1}^{n-1} |C z_i|_Q^2 + |C z_n|_P^2 + sum_{i<n} |u_i|_R^2`,
/// `z+ = A z + B u`, by the Riccati recursion: `K = -(R + B' X_1 B)^-1 B' X_1 A` with
/// `X_n = C' P C`, `X_i = C' Q C + A' X_(i+1) A - A' X_(i+1) B (R + B' X_(i+1) B)^-1 B' X_(i+1) A`.
fn riccati_first_move_gain(model: &MatrixModel, n: usize) -> Mat<f64> {
    let (a, b, c) = (&model.a, &model.b, &model.c);
    let q = Mat::from_fn(3, 3, |i, j| if i == j { [1.0, 1.0, 0.5][i] } else { 0.0 });
    let p = Mat::from_fn(3, 3, |i, j| if i == j { 0.5 } else { 0.0 });
    let r = Mat::from_fn(2, 2, |i, j| if i == j { 0.4 } else { 0.0 });
    let q_z = c.transpose() * &q * c;
    let mut x = c.transpose() * &p * c;
    for _ in 1..n {
        let s = &r + b.transpose() * &x * b;
        let s_inv = s.partial_piv_lu().inverse();
        let xa = &x * a;
        let bxa = b.transpose() * &xa;
        x = &q_z + a.transpose() * &xa - bxa.transpose() * &s_inv * &bxa;
    }
    let s = &r + b.transpose() * &x * b;
    let s_inv = s.partial_piv_lu().inverse();
    -(s_inv * b.transpose() * &x * a)
}

#[test]
fn the_correction_is_the_riccati_first_move_gain_of_the_remaining_horizon() {
    let model = kinematic(Lifting::WorldPose);
    let horizon = 8;
    let mut planner = LiftedMpc::new(
        Arc::new(model.clone()),
        config(horizon, BetweenSolvesMode::Feedback),
    )
    .expect("planner");
    let reference = curved_reference(horizon + 1);
    let start = Pose::new(0.2, -0.3, 0.05);
    let previous = Command::new(5.0, 0.0);
    let plan = solve(&mut planner, start, &reference, horizon, previous);
    let deviation = [0.05, -0.1, 0.02];
    for index in 1..horizon {
        // The plan's prediction for this step (C = I on the pose, the constant stays 1).
        let predicted = plan.predicted[index - 1];
        let perturbed = Pose::new(
            predicted.x + deviation[0],
            predicted.y + deviation[1],
            predicted.yaw + deviation[2],
        );
        // The plan was followed up to this step.
        let applied = plan.commands[index - 1];
        let command =
            between(&mut planner, perturbed, index, &plan.commands, applied).expect("a correction");
        let gain = riccati_first_move_gain(&model, horizon - index);
        let expected: [f64; 2] = std::array::from_fn(|r| {
            plan.commands[index].to_vec()[r]
                + (0..3).map(|c| gain[(r, c)] * deviation[c]).sum::<f64>()
        });
        assert!((command.v - expected[0]).abs() < 1e-9, "v at {index}");
        assert!(
            (command.delta - expected[1]).abs() < 1e-9,
            "delta at {index}"
        );
        // At the predicted state itself there is nothing to correct.
        let exact =
            between(&mut planner, predicted, index, &plan.commands, applied).expect("a command");
        assert!((exact.v - plan.commands[index].v).abs() < 1e-12);
        assert!((exact.delta - plan.commands[index].delta).abs() < 1e-12);
    }
    // Outside the plan, or for another plan: no correction.
    let last = plan.predicted[horizon - 1];
    assert!(between(&mut planner, last, horizon, &plan.commands, previous).is_none());
    let other = vec![Command::new(1.0, 0.0); horizon];
    assert!(between(&mut planner, last, 2, &other, previous).is_none());
}

#[test]
fn the_corrected_command_is_the_first_move_of_a_fresh_solve_of_the_remaining_problem() {
    // A rate weight (so the applied previous command matters), a time-varying reference, and
    // a previous command that is not the planned one.
    let model = kinematic(Lifting::WorldPose);
    let horizon = 10;
    let mut with_rate = config(horizon, BetweenSolvesMode::Feedback);
    with_rate.rate_weight = Some(Weight::Full(vec![vec![0.3, 0.1], vec![0.1, 0.2]]));
    let mut planner = LiftedMpc::new(Arc::new(model.clone()), with_rate.clone()).expect("planner");
    let mut fresh = LiftedMpc::new(Arc::new(model), with_rate).expect("planner");
    let reference = curved_reference(horizon + 1);
    let plan = solve(
        &mut planner,
        Pose::new(0.1, 0.2, -0.04),
        &reference,
        horizon,
        Command::new(4.8, 0.01),
    );
    for index in [1, 4, 9] {
        let predicted = plan.predicted[index - 1];
        let perturbed = Pose::new(predicted.x - 0.07, predicted.y + 0.12, predicted.yaw - 0.03);
        let applied = Command::new(
            plan.commands[index - 1].v + 0.2,
            plan.commands[index - 1].delta - 0.01,
        );
        let command =
            between(&mut planner, perturbed, index, &plan.commands, applied).expect("correction");
        let resolved = solve(
            &mut fresh,
            perturbed,
            &reference[index..],
            horizon - index,
            applied,
        );
        let first = resolved.commands[0];
        assert!((command.v - first.v).abs() < 1e-9, "v at {index}");
        assert!(
            (command.delta - first.delta).abs() < 1e-9,
            "delta at {index}"
        );
    }
}

/// The kinematic linearisation lifting `[0, 0, 0, 1]` in the frame of the current pose, with
/// its frame map (the pose moves with the frame).
fn local_frame() -> MatrixModel {
    MatrixModel {
        frame_map: Some(FrameMap::unscaled_pose(4, None).expect("frame map")),
        ..kinematic(Lifting::LocalPose)
    }
}

#[test]
fn a_plan_in_the_frame_of_its_pose_is_corrected_in_that_frame() {
    // Solved at the world origin, the local frame of the plan is the world frame: the
    // feedback of the local-frame model, whose current lift is in the frame of a turned and
    // moved pose, must equal the world-frame model's.
    let horizon = 8;
    let mode = BetweenSolvesMode::Feedback;
    let mut local =
        LiftedMpc::new(Arc::new(local_frame()), config(horizon, mode)).expect("planner");
    let mut world = LiftedMpc::new(
        Arc::new(kinematic(Lifting::WorldPose)),
        config(horizon, mode),
    )
    .expect("planner");
    let reference = curved_reference(horizon + 1);
    let origin = Pose::new(0.0, 0.0, 0.0);
    let previous = Command::new(5.0, 0.0);
    let local_plan = solve(&mut local, origin, &reference, horizon, previous);
    let world_plan = solve(&mut world, origin, &reference, horizon, previous);
    for index in [2, 5] {
        let predicted = world_plan.predicted[index - 1];
        let perturbed = Pose::new(predicted.x + 0.1, predicted.y - 0.08, predicted.yaw + 0.3);
        let applied = world_plan.commands[index - 1];
        let from_local = between(&mut local, perturbed, index, &local_plan.commands, applied)
            .expect("correction");
        let from_world = between(&mut world, perturbed, index, &world_plan.commands, applied)
            .expect("correction");
        assert!((from_local.v - from_world.v).abs() < 1e-9, "v at {index}");
        assert!((from_local.delta - from_world.delta).abs() < 1e-9);
        assert!((from_world.delta - world_plan.commands[index].delta).abs() > 1e-3);
    }
    // Without a frame map a local-frame plan gets no correction.
    let mut unmapped = LiftedMpc::new(
        Arc::new(kinematic(Lifting::LocalPose)),
        config(horizon, mode),
    )
    .expect("planner");
    let plan = solve(&mut unmapped, origin, &reference, horizon, previous);
    let pose = plan.predicted[2];
    assert!(between(&mut unmapped, pose, 3, &plan.commands, plan.commands[2]).is_none());
}

/// Solves at the first step and whenever the plan is used up; applies it in between.
struct SolveOnce {
    horizon: usize,
}

impl SolveSchedule for SolveOnce {
    fn name(&self) -> &str {
        "solve-once"
    }
    fn max_horizon(&self) -> usize {
        self.horizon
    }
    fn decide(&mut self, context: &ScheduleContext<'_>) -> ScheduleDecision {
        match context.plan {
            Some(_) => ScheduleDecision::ApplyStored,
            None => ScheduleDecision::Solve {
                reason: SolveReason::Initial,
                horizon: self.horizon,
            },
        }
    }
    fn record(&mut self, _solve: &SolveInfo) {}
    fn reset(&mut self) {}
}

/// The commands a controller applies over `steps` on the exact model from `start`, with
/// `kick` added to the pose after step 3.
fn closed_loop(mode: BetweenSolvesMode, kick: [f64; 3], steps: usize) -> Vec<Command> {
    let model = kinematic(Lifting::WorldPose);
    let horizon = 12;
    let planner = LiftedMpc::new(Arc::new(model.clone()), config(horizon, mode)).expect("ok");
    let mut controller = RecedingHorizon::new(planner, SolveOnce { horizon }, 0);
    let reference = curved_reference(40);
    let mut z = vec![0.2, -0.3, 0.05, 1.0];
    let mut previous = Command::new(5.0, 0.0);
    let mut commands = Vec::new();
    for step in 0..steps {
        let outputs = vec![z[..3].to_vec()];
        let output = controller.control(&ControlContext {
            step,
            t: 0.1 * step as f64,
            window: Window {
                outputs: &outputs,
                inputs: &[],
            },
            reference: &reference[step..],
            disturbance: None,
            previous_command: previous,
        });
        previous = output.command;
        commands.push(output.command);
        let next = simulate(&model, &z, &[[output.command.v, output.command.delta]]);
        z[..3].copy_from_slice(&next[0]);
        if step == 3 {
            for (z, k) in z.iter_mut().zip(kick) {
                *z += k;
            }
        }
    }
    commands
}

#[test]
fn on_the_exact_model_without_noise_the_feedback_changes_nothing() {
    let steps = 11;
    let open = closed_loop(BetweenSolvesMode::OpenLoop, [0.0; 3], steps);
    let feedback = closed_loop(BetweenSolvesMode::Feedback, [0.0; 3], steps);
    for (step, (a, b)) in open.iter().zip(&feedback).enumerate() {
        assert!((a.v - b.v).abs() < 1e-12, "v at {step}");
        assert!((a.delta - b.delta).abs() < 1e-12, "delta at {step}");
    }
    // A push off the plan is corrected from the next step on (and only with feedback).
    let kick = [0.0, 0.2, 0.0];
    let open_kicked = closed_loop(BetweenSolvesMode::OpenLoop, kick, steps);
    let feedback_kicked = closed_loop(BetweenSolvesMode::Feedback, kick, steps);
    assert_eq!(open_kicked, open);
    assert_eq!(feedback_kicked[..4], feedback[..4]);
    // Pushed 0.2 m to the left of the plan before step 4: steer right.
    assert!(feedback_kicked[4].delta < feedback[4].delta - 1e-3);
}

#[test]
fn an_unknown_setting_is_refused_naming_the_key() {
    let error = "closed_loop"
        .parse::<BetweenSolvesMode>()
        .expect_err("not a mode");
    assert!(matches!(
        &error,
        MpcError::UnknownSetting {
            key: "between_solves",
            value,
            ..
        } if value == "closed_loop"
    ));
    assert!(error.to_string().contains("between_solves"));
    assert_eq!(
        "open_loop".parse::<BetweenSolvesMode>(),
        Ok(BetweenSolvesMode::OpenLoop)
    );
    assert_eq!(
        "feedback".parse::<BetweenSolvesMode>(),
        Ok(BetweenSolvesMode::Feedback)
    );
    // Open loop: the planner leaves the stored command alone.
    let horizon = 5;
    let mut planner = LiftedMpc::new(
        Arc::new(kinematic(Lifting::WorldPose)),
        config(horizon, BetweenSolvesMode::OpenLoop),
    )
    .expect("planner");
    let reference = curved_reference(horizon + 1);
    let plan = solve(
        &mut planner,
        Pose::default(),
        &reference,
        horizon,
        Command::new(5.0, 0.0),
    );
    let pushed = Pose::new(plan.predicted[0].x, plan.predicted[0].y + 0.5, 0.0);
    assert!(between(&mut planner, pushed, 1, &plan.commands, plan.commands[0]).is_none());
}

#[test]
fn a_drift_the_plan_predicted_is_not_corrected_again() {
    // Planned with a disturbance estimate d (prediction `y(k + i) += i d`), corrected at step
    // i with the estimate d' of that step: the first move of a fresh solve of the remaining
    // problem with d', from the perturbed pose and the applied previous command.
    let model = kinematic(Lifting::WorldPose);
    let horizon = 9;
    let planner_config = config(horizon, BetweenSolvesMode::Feedback);
    let mut planner = LiftedMpc::new(Arc::new(model.clone()), planner_config.clone()).expect("ok");
    let mut fresh = LiftedMpc::new(Arc::new(model), planner_config).expect("ok");
    let reference = curved_reference(horizon + 1);
    let planned_with = [0.01, -0.02, 0.003];
    let now = [0.015, -0.01, 0.001];
    let request = |planner: &mut LiftedMpc, pose: Pose, from: usize, d: &[f64], prev: Command| {
        solve_with_disturbance(
            planner,
            pose,
            &reference[from..],
            horizon - from,
            prev,
            Some(d),
        )
    };
    let plan = request(
        &mut planner,
        Pose::new(0.0, 0.1, 0.02),
        0,
        &planned_with,
        Command::new(5.0, 0.0),
    );
    for index in [2, 6] {
        let predicted = plan.predicted[index - 1];
        let perturbed = Pose::new(predicted.x + 0.04, predicted.y - 0.05, predicted.yaw + 0.01);
        let previous = plan.commands[index - 1];
        let command = between_with_disturbance(
            &mut planner,
            perturbed,
            index,
            &plan.commands,
            previous,
            Some(&now),
        )
        .expect("correction");
        let first = request(&mut fresh, perturbed, index, &now, previous).commands[0];
        assert!((command.v - first.v).abs() < 1e-9, "v at {index}");
        assert!(
            (command.delta - first.delta).abs() < 1e-9,
            "delta at {index}"
        );
    }
}

/// The plan's steps whose steering rate row holds with equality (`|delta_s - delta_(s-1)|` at
/// the bound, step 0 against the previous command), read from the plan's commands.
fn steps_at_the_rate_bound(plan: &Plan, previous: Command, bound: f64) -> Vec<usize> {
    (0..plan.commands.len())
        .filter(|&s| {
            let before = if s == 0 {
                previous.delta
            } else {
                plan.commands[s - 1].delta
            };
            ((plan.commands[s].delta - before).abs() - bound).abs() < 1e-9
        })
        .collect()
}

#[test]
fn where_the_plan_has_an_active_bound_from_that_step_on_the_stored_command_stands() {
    // 0.3 m off the path with a tight steering-rate bound: the plan's first moves turn at the
    // bound (through step 5), the later ones are free.
    let model = kinematic(Lifting::WorldPose);
    let horizon = 12;
    let rate = 0.08;
    let bounded = |mode| MpcConfig {
        bounds: tracking_core::InputBounds {
            ddelta_max: Some(rate),
            ..loose_bounds()
        },
        ..config(horizon, mode)
    };
    let reference = curved_reference(horizon + 1);
    let start = Pose::new(0.0, -0.3, 0.0);
    let previous = Command::new(5.0, 0.0);
    let mut gated = LiftedMpc::new(
        Arc::new(model.clone()),
        bounded(BetweenSolvesMode::Feedback),
    )
    .expect("planner");
    let mut always = LiftedMpc::new(Arc::new(model), bounded(BetweenSolvesMode::FeedbackAlways))
        .expect("planner");
    let plan = solve(&mut gated, start, &reference, horizon, previous);
    let plan_always = solve(&mut always, start, &reference, horizon, previous);
    assert_eq!(plan.commands, plan_always.commands);
    let at_bound = steps_at_the_rate_bound(&plan, previous, rate);
    let last = *at_bound.last().expect("the rate bound is active");
    assert!(
        last + 1 < horizon,
        "the plan leaves the bound within its horizon"
    );
    let deviation = [0.05, -0.1, 0.02];
    for index in 1..horizon {
        let predicted = plan.predicted[index - 1];
        let perturbed = Pose::new(
            predicted.x + deviation[0],
            predicted.y + deviation[1],
            predicted.yaw + deviation[2],
        );
        let applied = plan.commands[index - 1];
        let corrected = between(&mut always, perturbed, index, &plan.commands, applied)
            .expect("feedback_always corrects at every step");
        let gated_command = between(&mut gated, perturbed, index, &plan.commands, applied);
        if index <= last {
            assert_eq!(
                gated_command, None,
                "step {index}: a bound is active from here"
            );
        } else {
            // No bound left: the same correction, which moves the command.
            assert_eq!(gated_command, Some(corrected), "step {index}");
            assert!((corrected.delta - plan.commands[index].delta).abs() > 1e-6);
        }
    }
}
