//! Integration tests of `mpc-qp`: the condensed QP against independent computations (dense
//! least squares, KKT conditions), the planner's frames, disturbance and errors, and the
//! periodic controller's fallback chain.

use crate::support;
use tracking_core::CoreError;

use faer::linalg::solvers::SolveLstsq;
use faer::{Mat, Side};
use mpc_qp::{
    CondensedQp, LiftedMpc, MpcConfig, MpcError, PeriodicMpc, QpInput, QpParameters, SlackPenalty,
    SolvePath, SolverSettings, TerminalSet, Weight, periodic_mpc,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;
use std::sync::Arc;
use support::{
    Lifting, MatrixModel, kinematic_linearisation, line_reference, loose_bounds,
    next_world_pose_lift, simulate,
};
use tracking_core::{
    Command, ControlContext, Controller, DynError, Fallback, FallbackCause, InputBounds,
    InputTransform, Plan, PlanRequest, PlanStatus, Planner, Pose, ReferenceSample, SolveFailure,
    SolveMethod, Window,
};

fn window_at(outputs: &[Vec<f64>]) -> Window<'_> {
    Window {
        outputs,
        inputs: &[],
    }
}

fn request<'a>(
    outputs: &'a [Vec<f64>],
    reference: &'a [ReferenceSample],
    horizon: usize,
    previous: Command,
    disturbance: Option<&'a [f64]>,
) -> PlanRequest<'a> {
    PlanRequest {
        window: window_at(outputs),
        reference,
        horizon,
        previous_command: previous,
        disturbance,
        estimate: None,
    }
}

fn unconstrained_config(horizon: usize) -> MpcConfig {
    MpcConfig {
        terminal_radius: None,
        max_horizon: horizon,
        bounds: loose_bounds(),
        ..MpcConfig::default()
    }
}

fn kinematic(lifting: Lifting) -> MatrixModel {
    kinematic_linearisation(5.0, 2.6, 0.1, lifting)
}

#[test]
fn unconstrained_plan_equals_dense_least_squares() {
    // Independent solve: the cost of eq. (33) written as one stacked least-squares problem
    // ||W (M U - t)||^2, with M built by simulating unit input pulses through the model.
    let model = kinematic_linearisation(5.0, 2.6, 0.1, Lifting::PoseAndTrig);
    // Give the trig observables some dynamics so that A is not just the kinematic one.
    let mut model = model;
    model.a = Mat::from_fn(6, 6, |i, j| {
        let base = [
            [1.0, 0.0, 0.0, 0.0, 0.1, 0.0],
            [0.0, 1.0, 0.0, 0.5, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.99, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.99, 0.01],
            [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        ];
        base[i][j]
    });
    model.c = Mat::from_fn(3, 6, |i, j| {
        f64::from(u8::from(i == j)) + 0.1 * f64::from(u8::from(j == 3 + i))
    });
    model.b = Mat::from_fn(6, 2, |i, j| {
        let base = [
            [0.1, 0.0],
            [0.0, 0.048],
            [0.0, 0.19],
            [0.0, 0.19],
            [0.0, 0.0],
            [0.0, 0.0],
        ];
        base[i][j]
    });
    let horizon = 8;
    let mut config = unconstrained_config(horizon);
    config.rate_weight = Some(Weight::Full(vec![vec![0.3, 0.1], vec![0.1, 0.2]]));
    let mut planner = LiftedMpc::new(Arc::new(model.clone()), config).expect("valid planner");
    let outputs = vec![vec![0.3, 4.8, 0.02]];
    let mut reference = line_reference(0.0, horizon + 1, 5.0, 0.1);
    for (i, sample) in reference.iter_mut().enumerate() {
        sample.command.delta = 0.01 * i as f64;
    }
    let previous = Command::new(4.5, 0.05);
    let plan = planner
        .solve(&request(&outputs, &reference, horizon, previous, None))
        .expect("plan");
    assert_eq!(plan.status, PlanStatus::FastPath);

    let pose = Pose::new(0.3, 4.8, 0.02);
    let z0 = Lifting::PoseAndTrig
        .lift(window_at(&outputs))
        .expect("lifted")
        .z;
    let n_u = 2 * horizon;
    let free = simulate(&model, &z0, &vec![[0.0, 0.0]; horizon]);
    let mut columns = Vec::new();
    for c in 0..n_u {
        let mut inputs = vec![[0.0, 0.0]; horizon];
        inputs[c / 2][c % 2] = 1.0;
        let response = simulate(&model, &z0, &inputs);
        columns.push(
            (0..horizon)
                .flat_map(|i| (0..3).map(move |k| (i, k)))
                .map(|(i, k)| response[i][k] - free[i][k])
                .collect::<Vec<f64>>(),
        );
    }
    // Rows: outputs (sqrt Q or sqrt P), inputs (sqrt R), rate (Cholesky of S).
    let q: [f64; 3] = [1.0, 1.0, 0.5];
    let p: [f64; 3] = [0.5, 0.5, 0.5];
    let r: [f64; 2] = [0.4, 0.4];
    let s = Mat::from_fn(2, 2, |i, j| [[0.3, 0.1], [0.1, 0.2]][i][j]);
    let s_half = s.llt(Side::Lower).expect("spd").L().transpose().to_owned();
    let n_rows = 3 * horizon + 2 * horizon + 2 * horizon;
    let mut m = Mat::<f64>::zeros(n_rows, n_u);
    let mut t = Mat::<f64>::zeros(n_rows, 1);
    for i in 0..horizon {
        for k in 0..3 {
            let w = if i + 1 == horizon { p[k] } else { q[k] }.sqrt();
            let row = 3 * i + k;
            for c in 0..n_u {
                m[(row, c)] = w * columns[c][row];
            }
            let target = reference[i + 1].pose.to_array()[k];
            t[(row, 0)] = w * (target - free[i][k]);
        }
        for k in 0..2 {
            let row = 3 * horizon + 2 * i + k;
            m[(row, 2 * i + k)] = r[k].sqrt();
            t[(row, 0)] = r[k].sqrt() * reference[i].command.to_vec()[k];
        }
        // S^(1/2) (u_i - u_{i-1}).
        for a in 0..2 {
            let row = 5 * horizon + 2 * i + a;
            for b in 0..2 {
                m[(row, 2 * i + b)] += s_half[(a, b)];
                if i > 0 {
                    m[(row, 2 * (i - 1) + b)] -= s_half[(a, b)];
                } else {
                    t[(row, 0)] += s_half[(a, b)] * previous.to_vec()[b];
                }
            }
        }
    }
    let least_squares = m.qr().solve_lstsq(&t);
    for (i, command) in plan.commands.iter().enumerate() {
        assert!(
            (command.v - least_squares[(2 * i, 0)]).abs() < 1e-8,
            "v at {i}"
        );
        assert!(
            (command.delta - least_squares[(2 * i + 1, 0)]).abs() < 1e-8,
            "delta at {i}"
        );
    }
    // The cost reported is eq. (33) plus the rate term at the optimum: the residual norm plus
    // the constant i = 0 output term.
    let residual = &m * &least_squares - &t;
    let mut expected_cost: f64 = (0..n_rows).map(|i| residual[(i, 0)].powi(2)).sum();
    let e0 = [
        pose.x - reference[0].pose.x,
        pose.y - reference[0].pose.y,
        pose.yaw,
    ];
    expected_cost += (0..3).map(|k| q[k] * e0[k] * e0[k]).sum::<f64>();
    assert!((plan.cost - expected_cost).abs() < 1e-8 * expected_cost.max(1.0));
}

/// A random constrained instance: model, weights, bounds, terminal set, and a step's input.
struct RandomInstance {
    theta: Mat<f64>,
    q: Mat<f64>,
    p: Mat<f64>,
    r: Mat<f64>,
    s: Mat<f64>,
    terminal: TerminalSet,
    magnitude: Vec<tracking_core::LinearInputConstraint>,
    rate_bounds: Vec<Option<f64>>,
    free: Vec<f64>,
    reference_outputs: Vec<f64>,
    reference_inputs: Vec<f64>,
    previous: Vec<f64>,
    horizon: usize,
    transform: InputTransform,
}

fn random_instance(seed: u64) -> RandomInstance {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n_lift = 5;
    let horizon = rng.random_range(3..=12);
    let a = Mat::from_fn(n_lift, n_lift, |i, j| {
        f64::from(u8::from(i == j)) * 0.95 + rng.random_range(-0.1..0.1)
    });
    let b = Mat::from_fn(n_lift, 2, |_, _| rng.random_range(-0.3..0.3));
    let c = Mat::from_fn(3, n_lift, |_, _| rng.random_range(-1.0..1.0));
    let theta = support::linear_prediction(&a, &b, &c, horizon)
        .theta(horizon)
        .to_owned();
    let p = support::random_spd(&mut rng, 3, 0.2);
    let terminal = TerminalSet {
        factor_transpose: p.llt(Side::Lower).expect("spd").L().transpose().to_owned(),
        radius: rng.random_range(0.05..0.5),
    };
    let bounds = InputBounds {
        v_min: 0.0,
        v_max: rng.random_range(3.0..8.0),
        delta_max: rng.random_range(0.2..0.6),
        dv_max: Some(rng.random_range(0.2..1.0)),
        ddelta_max: Some(rng.random_range(0.02..0.1)),
    };
    let transform = InputTransform::SpeedTimesTanSteer;
    let previous_command = Command::new(rng.random_range(1.0..3.0), rng.random_range(-0.1..0.1));
    RandomInstance {
        q: support::random_spd(&mut rng, 3, 0.05),
        r: support::random_spd(&mut rng, 2, 0.1),
        s: support::random_spd(&mut rng, 2, 0.0),
        p,
        terminal,
        magnitude: transform.magnitude_constraints(&bounds),
        rate_bounds: transform.rate_bounds(&bounds, 2.0).to_vec(),
        free: (0..3 * horizon)
            .map(|_| rng.random_range(-3.0..3.0))
            .collect(),
        reference_outputs: (0..3 * horizon)
            .map(|_| rng.random_range(-3.0..3.0))
            .collect(),
        reference_inputs: (0..horizon)
            .flat_map(|_| {
                transform.forward(Command::new(
                    rng.random_range(0.0..6.0),
                    rng.random_range(-0.5..0.5),
                ))
            })
            .collect(),
        previous: transform.forward(previous_command).to_vec(),
        theta,
        horizon,
        transform,
    }
}

fn build_qp(instance: &RandomInstance) -> CondensedQp {
    CondensedQp::new(&QpParameters {
        theta: instance.theta.as_ref(),
        n_out: 3,
        n_in: 2,
        output_weight: instance.q.as_ref(),
        terminal_weight: instance.p.as_ref(),
        input_weight: instance.r.as_ref(),
        rate_weight: Some(instance.s.as_ref()),
        magnitude: &instance.magnitude,
        rate_bounds: &instance.rate_bounds,
        terminal: Some(&instance.terminal),
        slack_penalty: SlackPenalty::default(),
        settings: SolverSettings::default(),
    })
    .expect("valid qp")
}

fn input_of(instance: &RandomInstance) -> QpInput<'_> {
    QpInput {
        free_response: &instance.free,
        reference_outputs: &instance.reference_outputs,
        reference_inputs: &instance.reference_inputs,
        previous_input: &instance.previous,
    }
}

/// Asserts the KKT conditions of the problem of `instance` at `solution`, with the problem
/// rebuilt from its definition (dense H and g, constraint rows from the constraint list):
/// stationarity below `1e-6 (1 + |grad|)`, primal feasibility to 1e-6, dual feasibility,
/// complementarity `|s'z| < 1e-6 (1 + max |z|)`, and every bound on the physical commands.
fn assert_kkt(
    seed: u64,
    instance: &RandomInstance,
    layout: &mpc_qp::ConstraintLayout,
    solution: &mpc_qp::QpSolution,
) {
    let horizon = instance.horizon;
    let n_u = 2 * horizon;
    let n = n_u + 1;
    // Objective 1/2 x'Px + q'x with P = 2 H, q = 2 g on U; linear and quadratic slack.
    let mut qbar = Mat::<f64>::zeros(3 * horizon, 3 * horizon);
    for i in 0..horizon {
        let w = if i + 1 == horizon {
            &instance.p
        } else {
            &instance.q
        };
        qbar.as_mut().submatrix_mut(3 * i, 3 * i, 3, 3).copy_from(w);
    }
    let mut difference = Mat::<f64>::zeros(n_u, n_u);
    let mut rbar = Mat::<f64>::zeros(n_u, n_u);
    let mut sbar = Mat::<f64>::zeros(n_u, n_u);
    for i in 0..horizon {
        rbar.as_mut()
            .submatrix_mut(2 * i, 2 * i, 2, 2)
            .copy_from(&instance.r);
        sbar.as_mut()
            .submatrix_mut(2 * i, 2 * i, 2, 2)
            .copy_from(&instance.s);
        for k in 0..2 {
            difference[(2 * i + k, 2 * i + k)] = 1.0;
            if i > 0 {
                difference[(2 * i + k, 2 * (i - 1) + k)] = -1.0;
            }
        }
    }
    let theta = &instance.theta;
    let h =
        theta.transpose() * &qbar * theta + &rbar + difference.transpose() * &sbar * &difference;
    let offset = Mat::from_fn(3 * horizon, 1, |i, _| {
        instance.free[i] - instance.reference_outputs[i]
    });
    let u_ref = Mat::from_fn(n_u, 1, |i, _| instance.reference_inputs[i]);
    let mut previous_term = Mat::<f64>::zeros(n_u, 1);
    for a in 0..2 {
        previous_term[(a, 0)] = (0..2)
            .map(|b| instance.s[(a, b)] * instance.previous[b])
            .sum();
    }
    let g = theta.transpose() * &qbar * &offset - &rbar * &u_ref - &previous_term;

    // Constraint rows in clarabel's form A x + s = b, in the documented order.
    let layout = layout.clone();
    let n_rows = layout.terminal.as_ref().expect("terminal").end;
    let mut a = Mat::<f64>::zeros(n_rows, n);
    let mut b = vec![0.0; n_rows];
    let mut row = 0;
    for i in 0..horizon {
        for constraint in &instance.magnitude {
            a[(row, 2 * i)] = constraint.coefficients[0];
            a[(row, 2 * i + 1)] = constraint.coefficients[1];
            b[row] = constraint.upper;
            row += 1;
        }
    }
    assert_eq!(row, layout.magnitude.end);
    for i in 0..horizon {
        for j in 0..2 {
            let bound = instance.rate_bounds[j].expect("bounded");
            for sign in [1.0, -1.0] {
                a[(row, 2 * i + j)] = sign;
                if i > 0 {
                    a[(row, 2 * (i - 1) + j)] = -sign;
                    b[row] = bound;
                } else {
                    b[row] = bound + sign * instance.previous[j];
                }
                row += 1;
            }
        }
    }
    assert_eq!(row, layout.rate.end);
    a[(row, n_u)] = -1.0;
    row += 1;
    let soc = row;
    let lt = &instance.terminal.factor_transpose;
    a[(soc, n_u)] = -1.0;
    b[soc] = instance.terminal.radius;
    let last = theta.subrows(3 * (horizon - 1), 3);
    let mapped = lt * last;
    for k in 0..3 {
        for c in 0..n_u {
            a[(soc + 1 + k, c)] = -mapped[(k, c)];
        }
        b[soc + 1 + k] = (0..3)
            .map(|j| lt[(k, j)] * offset[(3 * (horizon - 1) + j, 0)])
            .sum();
    }

    let x = Mat::from_fn(n, 1, |i, _| {
        if i < n_u {
            solution.inputs[i]
        } else {
            solution.slack
        }
    });
    let z = Mat::from_fn(n_rows, 1, |i, _| solution.duals[i]);
    let penalty = SlackPenalty::default();
    // Stationarity: grad f(x) + A' z = 0.
    let mut gradient = Mat::<f64>::zeros(n, 1);
    let hu = &h * x.subrows(0, n_u);
    for i in 0..n_u {
        gradient[(i, 0)] = 2.0 * hu[(i, 0)] + 2.0 * g[(i, 0)];
    }
    gradient[(n_u, 0)] = penalty.linear + 2.0 * penalty.quadratic * solution.slack;
    let stationarity = &gradient + a.transpose() * &z;
    let scale = 1.0 + (0..n).map(|i| gradient[(i, 0)].abs()).fold(0.0, f64::max);
    for i in 0..n {
        assert!(
            stationarity[(i, 0)].abs() < 1e-6 * scale,
            "seed {seed}: stationarity {i} = {}",
            stationarity[(i, 0)]
        );
    }
    // Primal feasibility and slack s = b - A x.
    let ax = &a * &x;
    let s: Vec<f64> = (0..n_rows).map(|i| b[i] - ax[(i, 0)]).collect();
    for i in 0..soc {
        assert!(s[i] > -1e-6, "seed {seed}: row {i} violated by {}", -s[i]);
    }
    let cone_norm = (1..4).map(|k| s[soc + k].powi(2)).sum::<f64>().sqrt();
    assert!(
        cone_norm <= s[soc] + 1e-6,
        "seed {seed}: terminal cone violated"
    );
    // Dual feasibility.
    for i in 0..soc {
        assert!(z[(i, 0)] > -1e-9, "seed {seed}: dual {i} = {}", z[(i, 0)]);
    }
    let dual_norm = (1..4).map(|k| z[(soc + k, 0)].powi(2)).sum::<f64>().sqrt();
    assert!(
        dual_norm <= z[(soc, 0)] + 1e-6,
        "seed {seed}: dual cone violated"
    );
    // Complementarity.
    let complementarity: f64 = (0..n_rows).map(|i| s[i] * z[(i, 0)]).sum();
    // Relative to the largest multiplier: an active slack has multipliers near the penalty
    // `linear + 2 quadratic sigma`, thousands here.
    let dual_scale = 1.0 + (0..n_rows).map(|i| z[(i, 0)].abs()).fold(0.0, f64::max);
    assert!(
        complementarity.abs() < 1e-6 * dual_scale,
        "seed {seed}: s'z = {complementarity}, largest dual {dual_scale}"
    );
    // Every bound holds on the physical commands.
    let transform = instance.transform;
    let mut previous = transform.inverse(&instance.previous);
    for i in 0..horizon {
        let command = transform.inverse(&solution.inputs[2 * i..2 * i + 2]);
        for constraint in &instance.magnitude {
            let value = constraint.coefficients[0] * solution.inputs[2 * i]
                + constraint.coefficients[1] * solution.inputs[2 * i + 1];
            assert!(value <= constraint.upper + 1e-6);
        }
        assert!(command.v >= -1e-6);
        assert!((command.v - previous.v).abs() <= instance.rate_bounds[0].expect("dv") + 1e-6);
        previous = command;
    }
}

#[test]
fn random_constrained_instances_satisfy_kkt_conditions() {
    // The test rebuilds the problem from its definition (dense H and g, constraint rows from
    // the constraint list) and checks clarabel's primal and dual point against it.
    let mut slack_seen = 0;
    for seed in 0..12 {
        let instance = random_instance(seed);
        let mut qp = build_qp(&instance);
        let solution = qp.solve_with_solver(&input_of(&instance)).expect("solved");
        assert_kkt(seed, &instance, qp.layout(), &solution);
        if solution.status == PlanStatus::SolvedWithSlack {
            slack_seen += 1;
        }
    }
    // The random references are mostly out of reach (11 of the 12 seeds need the slack), so
    // the checks above cover both the slack's multiplier and a plain solve.
    assert!(
        slack_seen > 0 && slack_seen < 12,
        "{slack_seen} of 12 used the slack"
    );
}

/// The objective `f(U, sigma) = J(U) - c + linear sigma + quadratic sigma^2` of `instance`
/// evaluated by simulating the prediction `Y = Y_free + Theta U` (cost of eq. 33 without the
/// `i = 0` term, plus the rate term and the slack penalty).
fn objective(instance: &RandomInstance, solution: &mpc_qp::QpSolution) -> f64 {
    let horizon = instance.horizon;
    let u = &solution.inputs;
    let quadratic = |w: &Mat<f64>, e: &[f64]| -> f64 {
        (0..e.len())
            .flat_map(|i| (0..e.len()).map(move |j| (i, j)))
            .map(|(i, j)| e[i] * w[(i, j)] * e[j])
            .sum()
    };
    let mut cost = 0.0;
    for i in 0..horizon {
        let y: Vec<f64> = (0..3)
            .map(|k| {
                let r = 3 * i + k;
                instance.free[r] - instance.reference_outputs[r]
                    + (0..2 * horizon)
                        .map(|c| instance.theta[(r, c)] * u[c])
                        .sum::<f64>()
            })
            .collect();
        let w = if i + 1 == horizon {
            &instance.p
        } else {
            &instance.q
        };
        cost += quadratic(w, &y);
        let e: Vec<f64> = (0..2)
            .map(|k| u[2 * i + k] - instance.reference_inputs[2 * i + k])
            .collect();
        cost += quadratic(&instance.r, &e);
        let change: Vec<f64> = (0..2)
            .map(|k| {
                let before = if i == 0 {
                    instance.previous[k]
                } else {
                    u[2 * (i - 1) + k]
                };
                u[2 * i + k] - before
            })
            .collect();
        cost += quadratic(&instance.s, &change);
    }
    let penalty = SlackPenalty::default();
    cost + penalty.linear * solution.slack + penalty.quadratic * solution.slack.powi(2)
}

#[test]
fn active_set_path_from_clarabels_active_set_satisfies_kkt_conditions() {
    // Started from the rows where clarabel's multiplier exceeds its slack, the active-set
    // solver needs one iteration (the terminal cone's activity and the slack found exactly)
    // and returns a point that passes the same KKT checks as clarabel's, with an objective
    // no worse than clarabel's (which is feasible to 1e-8).
    let mut slack_seen = 0;
    let mut one_step = 0;
    for seed in 0..12 {
        let instance = random_instance(seed);
        let mut qp = build_qp(&instance);
        let reference = qp.solve_with_solver(&input_of(&instance)).expect("solved");
        let n_polyhedral = qp.layout().rate.end;
        let active: Vec<usize> = (0..n_polyhedral)
            .filter(|&r| reference.duals[r] > reference.primal_slacks[r])
            .collect();
        qp.set_active_set_guess(&active);
        let solution = qp
            .solve_active_set(&input_of(&instance))
            .expect("input")
            .unwrap_or_else(|stop| panic!("seed {seed}: active set {active:?}: {stop:?}"));
        let SolvePath::ActiveSet { steps } = solution.path else {
            panic!("seed {seed}: path {:?}", solution.path);
        };
        println!("seed {seed}: {steps} iterations");
        one_step += usize::from(steps == 1);
        assert_eq!(solution.iterations, 0);
        assert_eq!(solution.status, reference.status, "seed {seed}");
        assert_kkt(seed, &instance, qp.layout(), &solution);
        let (mine, theirs) = (
            objective(&instance, &solution),
            objective(&instance, &reference),
        );
        assert!(
            mine <= theirs + 1e-7 * theirs.abs().max(1.0),
            "seed {seed}: active set {mine}, clarabel {theirs}"
        );
        if solution.status == PlanStatus::SolvedWithSlack {
            slack_seen += 1;
        }
    }
    assert!(
        slack_seen > 0 && slack_seen < 12,
        "{slack_seen} of 12 used the slack"
    );
    assert_eq!(one_step, 12, "{one_step} of 12 in one iteration");
}

/// The default problem (kinematic linearisation, identity transform, the paper's weights and
/// lambda, default bounds) at horizon `horizon` for lifted state `z` at step `k` of the line.
fn kinematic_instance(horizon: usize, z: &[f64], k: usize, previous: &[f64]) -> RandomInstance {
    let model = kinematic(Lifting::WorldPose);
    let prediction = support::linear_prediction(&model.a, &model.b, &model.c, horizon);
    let f = prediction.free_response(horizon);
    let reference = line_reference(0.1 * k as f64, horizon + 1, 5.0, 0.1);
    let diagonal = |values: &[f64]| {
        Mat::from_fn(values.len(), values.len(), |i, j| {
            if i == j { values[i] } else { 0.0 }
        })
    };
    let bounds = MpcConfig::default().bounds;
    RandomInstance {
        theta: prediction.theta(horizon).to_owned(),
        q: diagonal(&[1.0, 1.0, 0.5]),
        p: diagonal(&[0.5, 0.5, 0.5]),
        r: diagonal(&[0.4, 0.4]),
        s: Mat::zeros(2, 2),
        terminal: TerminalSet {
            factor_transpose: diagonal(&[0.5f64.sqrt(); 3]),
            radius: 0.05,
        },
        magnitude: InputTransform::Identity.magnitude_constraints(&bounds),
        rate_bounds: InputTransform::Identity.rate_bounds(&bounds, 5.0).to_vec(),
        free: (0..3 * horizon)
            .map(|r| (0..z.len()).map(|c| f[(r, c)] * z[c]).sum())
            .collect(),
        reference_outputs: reference[1..]
            .iter()
            .flat_map(|s| s.pose.to_array())
            .collect(),
        reference_inputs: reference[..horizon]
            .iter()
            .flat_map(|s| s.command.to_vec())
            .collect(),
        previous: previous.to_vec(),
        horizon,
        transform: InputTransform::Identity,
    }
}

#[test]
fn active_set_path_in_a_closed_loop_satisfies_kkt_conditions() {
    // 5 m off the line at N = 20, the model as the plant: consecutive problems solved by
    // `solve`, whose active-set path starts from the previous active set shifted by a step.
    // Each of its points passes the KKT checks and is no worse than clarabel's.
    let horizon = 20;
    let model = kinematic(Lifting::WorldPose);
    let mut z = vec![0.0, 0.0, 0.0, 1.0];
    let mut previous = vec![5.0, 0.0];
    let mut qp = build_qp(&kinematic_instance(horizon, &z, 0, &previous));
    let mut reference_qp = build_qp(&kinematic_instance(horizon, &z, 0, &previous));
    let mut paths = [0; 3];
    for k in 0..60 {
        let instance = kinematic_instance(horizon, &z, k, &previous);
        let solution = qp.solve(&input_of(&instance)).expect("solved");
        match solution.path {
            SolvePath::Unconstrained => paths[0] += 1,
            SolvePath::ActiveSet { .. } => {
                paths[1] += 1;
                assert_kkt(k as u64, &instance, qp.layout(), &solution);
                let reference = reference_qp
                    .solve_with_solver(&input_of(&instance))
                    .expect("solved");
                let (mine, theirs) = (
                    objective(&instance, &solution),
                    objective(&instance, &reference),
                );
                assert!(
                    mine <= theirs + 1e-7 * theirs.abs().max(1.0),
                    "step {k}: active set {mine}, clarabel {theirs}"
                );
            }
            SolvePath::InteriorPoint => paths[2] += 1,
        }
        let command = [solution.inputs[0], solution.inputs[1]];
        z = next_world_pose_lift(&model, &z, command);
        previous = command.to_vec();
    }
    // Measured: the first problems need clarabel, most constrained ones then take the path.
    assert!(
        paths[1] >= 20,
        "paths (unconstrained, active set, clarabel): {paths:?}"
    );
}

#[test]
fn fast_path_and_solver_agree_where_both_apply() {
    let model = Arc::new(kinematic(Lifting::WorldPose));
    let config = MpcConfig {
        terminal_radius: Some(1.0),
        ..MpcConfig::default()
    };
    let mut planner = LiftedMpc::new(model, config).expect("valid planner");
    let reference = line_reference(0.0, 21, 5.0, 0.1);
    // Close to the line: the unconstrained minimiser respects every bound.
    let outputs = vec![vec![0.0, 4.97, 0.005]];
    let previous = Command::new(5.0, 0.0);
    let plan = planner
        .solve(&request(&outputs, &reference, 20, previous, None))
        .expect("plan");
    assert_eq!(plan.status, PlanStatus::FastPath);
    assert_eq!(plan.method, SolveMethod::Direct);

    let problem_input = |planner: &mut LiftedMpc| {
        // Same data as the planner forms: world-frame model, z = [x, y, yaw, 1].
        let f = planner.prediction().free_response(20).to_owned();
        let z = [0.0, 4.97, 0.005, 1.0];
        let free: Vec<f64> = (0..60)
            .map(|r| (0..4).map(|c| f[(r, c)] * z[c]).sum())
            .collect();
        let yr: Vec<f64> = reference[1..]
            .iter()
            .flat_map(|s| s.pose.to_array())
            .collect();
        let ur: Vec<f64> = reference[..20]
            .iter()
            .flat_map(|s| s.command.to_vec())
            .collect();
        let problem = planner.problem(20).expect("built");
        let input = QpInput {
            free_response: &free,
            reference_outputs: &yr,
            reference_inputs: &ur,
            previous_input: &[5.0, 0.0],
        };
        let (unconstrained, feasible) = problem.solve_unconstrained(&input).expect("input");
        let solved = problem.solve_with_solver(&input).expect("solved");
        (unconstrained, feasible, solved)
    };
    let (unconstrained, feasible, solved) = problem_input(&mut planner);
    assert!(feasible);
    assert_eq!(solved.status, PlanStatus::Solved);
    for (fast, slow) in unconstrained.iter().zip(&solved.inputs) {
        assert!((fast - slow).abs() < 1e-6, "fast {fast} solver {slow}");
    }
    for (i, command) in plan.commands.iter().enumerate() {
        assert!((command.v - unconstrained[2 * i]).abs() < 1e-12);
        assert!((command.delta - unconstrained[2 * i + 1]).abs() < 1e-12);
    }
}

/// The plan names the method that computed it: the active set by default (from a cold start,
/// at least one iteration per binding row), the interior point when the active set is off,
/// the same plan either way.
#[test]
fn the_plan_names_its_method_and_iterations() {
    let reference = line_reference(0.0, 21, 5.0, 0.1);
    let outputs = vec![vec![0.0, 0.0, 0.0]];
    let previous = Command::new(5.0, 0.0);
    let plan_with = |active_set_steps: u32| {
        let model = Arc::new(kinematic(Lifting::WorldPose));
        let mut config = MpcConfig::default();
        config.solver.active_set_steps = active_set_steps;
        let mut planner = LiftedMpc::new(model, config).expect("valid planner");
        planner
            .solve(&request(&outputs, &reference, 5, previous, None))
            .expect("plan")
    };
    let active = plan_with(400);
    let interior = plan_with(0);
    let SolveMethod::ActiveSet { iterations } = active.method else {
        panic!("expected the active set, got {:?}", active.method);
    };
    // 5 m off the line at N = 5: the rate bounds of the steering bind on every step, so the
    // active set needs at least one row a step.
    assert!(iterations >= 5, "{iterations} iterations");
    assert!(
        matches!(interior.method, SolveMethod::InteriorPoint { iterations } if iterations > 0),
        "{:?}",
        interior.method
    );
    for (a, b) in active.commands.iter().zip(&interior.commands) {
        assert!((a.v - b.v).abs() < 1e-6 && (a.delta - b.delta).abs() < 1e-6);
    }
}

#[test]
fn unreachable_terminal_set_gives_the_slack_status() {
    // 5 m off the line with 0.03 rad of steering change per step and a 0.5 s horizon: the
    // terminal set (radius 0.05) cannot be reached.
    let model = Arc::new(kinematic(Lifting::WorldPose));
    let mut planner = LiftedMpc::new(model, MpcConfig::default()).expect("valid planner");
    let reference = line_reference(0.0, 21, 5.0, 0.1);
    let outputs = vec![vec![0.0, 0.0, 0.0]];
    let previous = Command::new(5.0, 0.0);
    let plan = planner
        .solve(&request(&outputs, &reference, 5, previous, None))
        .expect("a plan, not an error");
    assert_eq!(plan.status, PlanStatus::SolvedWithSlack);
    let bounds = planner.config().bounds;
    let mut before = previous;
    for command in &plan.commands {
        assert!(bounds.contains(*command, 1e-9));
        assert!((command.delta - before.delta).abs() <= 0.03 + 1e-9);
        assert!((command.v - before.v).abs() <= 0.5 + 1e-9);
        before = *command;
    }
    // It steers left, towards the line, as hard as the rate bound allows.
    assert!((plan.commands[0].delta - 0.03).abs() < 1e-6);
    // The same planner serves a longer horizon with a solver of its own.
    let longer = planner
        .solve(&request(&outputs, &reference, 20, previous, None))
        .expect("plan");
    assert_eq!(longer.commands.len(), 20);
    // Every horizon was built with the planner, none by a solve.
    assert_eq!(
        planner.built_horizons(),
        (1..=planner.config().max_horizon).collect::<Vec<_>>()
    );
}

#[test]
fn a_hard_terminal_set_out_of_reach_is_an_error_and_in_reach_a_plan() {
    // The unreachable problem of `unreachable_terminal_set_gives_the_slack_status`, hard.
    let model = Arc::new(kinematic(Lifting::WorldPose));
    let config = MpcConfig {
        terminal_hard: true,
        ..MpcConfig::default()
    };
    let mut planner = LiftedMpc::new(model, config).expect("valid planner");
    let reference = line_reference(0.0, 21, 5.0, 0.1);
    let previous = Command::new(5.0, 0.0);
    let off = vec![vec![0.0, 0.0, 0.0]];
    match planner.solve(&request(&off, &reference, 5, previous, None)) {
        Err(MpcError::Infeasible { status }) => {
            assert!(status.contains("TerminalSetOutOfReach"), "{status}");
        }
        other => panic!("expected an infeasible terminal set, got {other:?}"),
    }
    // On the line (y = 5) the set is reachable: a plan without slack.
    let on = vec![vec![0.0, 5.0, 0.0]];
    let plan = planner
        .solve(&request(&on, &reference, 5, previous, None))
        .expect("a plan");
    assert_ne!(plan.status, PlanStatus::SolvedWithSlack);
}

#[test]
fn predictions_carry_the_disturbance_and_match_a_simulation() {
    let model = kinematic(Lifting::WorldPose);
    let mut planner =
        LiftedMpc::new(Arc::new(model.clone()), MpcConfig::default()).expect("valid planner");
    let reference = line_reference(0.0, 21, 5.0, 0.1);
    let outputs = vec![vec![0.0, 3.0, 0.1]];
    let d = [0.01, -0.02, 0.003];
    let plan = planner
        .solve(&request(
            &outputs,
            &reference,
            10,
            Command::new(5.0, 0.0),
            Some(&d),
        ))
        .expect("plan");
    let inputs: Vec<[f64; 2]> = plan.commands.iter().map(|c| [c.v, c.delta]).collect();
    let simulated = simulate(&model, &[0.0, 3.0, 0.1, 1.0], &inputs);
    for (i, (predicted, y)) in plan.predicted.iter().zip(&simulated).enumerate() {
        let steps = (i + 1) as f64;
        assert!((predicted.x - (y[0] + steps * d[0])).abs() < 1e-7);
        assert!((predicted.y - (y[1] + steps * d[1])).abs() < 1e-7);
        assert!((predicted.yaw - (y[2] + steps * d[2])).abs() < 1e-7);
    }
}

#[test]
fn lift_frame_and_yaw_wrap_do_not_change_the_plan() {
    // A model that predicts in the frame of the current pose is invariant to rotating the
    // whole problem; reference yaw given 2 pi away must be unwrapped.
    let model = Arc::new(kinematic(Lifting::LocalPose));
    let config = MpcConfig::default();
    let mut planner = LiftedMpc::new(model, config).expect("valid planner");
    let reference = line_reference(0.0, 21, 5.0, 0.1);
    let start = Pose::new(1.0, 3.0, 0.05);
    let d = [0.02, 0.01, 0.001];
    let base = planner
        .solve(&request(
            &[start.to_vec()],
            &reference,
            20,
            Command::new(5.0, 0.0),
            Some(&d),
        ))
        .expect("plan");

    let origin = Pose::new(-7.0, 2.0, 2.5);
    let rotate = |pose: Pose| pose.from_frame(origin);
    let rotated_reference: Vec<ReferenceSample> = reference
        .iter()
        .map(|s| ReferenceSample {
            pose: {
                let mut p = rotate(s.pose);
                p.yaw -= 2.0 * PI;
                p
            },
            ..*s
        })
        .collect();
    let (dx, dy) = origin.rotate_out_of(d[0], d[1]);
    let rotated_d = [dx, dy, d[2]];
    let rotated = planner
        .solve(&request(
            &[rotate(start).to_vec()],
            &rotated_reference,
            20,
            Command::new(5.0, 0.0),
            Some(&rotated_d),
        ))
        .expect("plan");
    assert_eq!(base.status, rotated.status);
    for (a, b) in base.commands.iter().zip(&rotated.commands) {
        assert!((a.v - b.v).abs() < 1e-6 && (a.delta - b.delta).abs() < 1e-6);
    }
    for (a, b) in base.predicted.iter().zip(&rotated.predicted) {
        let expected = rotate(*a);
        assert!((expected.x - b.x).abs() < 1e-6 && (expected.y - b.y).abs() < 1e-6);
        assert!((tracking_core::wrap_angle(expected.yaw - b.yaw)).abs() < 1e-6);
    }
    assert!((base.cost - rotated.cost).abs() < 1e-6 * base.cost.max(1.0));
}

fn downcast(error: &DynError) -> &MpcError {
    error.downcast_ref::<MpcError>().expect("an MpcError")
}

#[test]
fn bad_input_gives_typed_errors() {
    let model = kinematic(Lifting::WorldPose);
    // Weights.
    let bad_r = MpcConfig {
        input_weight: Weight::Diagonal(vec![0.4, -0.1]),
        ..MpcConfig::default()
    };
    assert!(matches!(
        LiftedMpc::new(Arc::new(model.clone()), bad_r),
        Err(MpcError::NotPositiveDefinite {
            required: "definite",
            ..
        })
    ));
    let indefinite_q = MpcConfig {
        output_weight: Weight::Full(vec![
            vec![1.0, 2.0, 0.0],
            vec![2.0, 1.0, 0.0],
            vec![0.0, 0.0, 1.0],
        ]),
        ..MpcConfig::default()
    };
    assert!(matches!(
        LiftedMpc::new(Arc::new(model.clone()), indefinite_q),
        Err(MpcError::NotPositiveDefinite {
            required: "semidefinite",
            ..
        })
    ));
    let asymmetric_p = MpcConfig {
        terminal_weight: Weight::Full(vec![
            vec![1.0, 0.1, 0.0],
            vec![0.0, 1.0, 0.0],
            vec![0.0, 0.0, 1.0],
        ]),
        ..MpcConfig::default()
    };
    assert!(matches!(
        LiftedMpc::new(Arc::new(model.clone()), asymmetric_p),
        Err(MpcError::NotSymmetric { .. })
    ));
    let short_q = MpcConfig {
        output_weight: Weight::Diagonal(vec![1.0, 1.0]),
        ..MpcConfig::default()
    };
    assert!(matches!(
        short_q.validate(3, 2),
        Err(MpcError::Core(CoreError::Dimension {
            expected: 3,
            got: 2,
            ..
        }))
    ));
    let bad_radius = MpcConfig {
        terminal_radius: Some(-0.1),
        ..MpcConfig::default()
    };
    assert!(matches!(
        bad_radius.validate(3, 2),
        Err(MpcError::Core(CoreError::InvalidParameter {
            name: "terminal_radius",
            ..
        }))
    ));
    // Model dimensions.
    let mut two_outputs = model.clone();
    two_outputs.c = Mat::zeros(2, 4);
    assert!(matches!(
        LiftedMpc::new(Arc::new(two_outputs), MpcConfig::default()),
        Err(MpcError::Core(CoreError::Dimension {
            expected: 3,
            got: 2,
            ..
        }))
    ));
    let mut nan_model = model.clone();
    nan_model.a[(0, 1)] = f64::NAN;
    assert!(matches!(
        LiftedMpc::new(Arc::new(nan_model), MpcConfig::default()),
        Err(MpcError::Core(CoreError::NonFinite { .. }))
    ));
    // A sample time that is not a positive finite number (A, B, C themselves finite).
    for sample_time in [f64::NAN, f64::INFINITY, 0.0, -0.1] {
        let mut timeless = model.clone();
        timeless.sample_time = sample_time;
        match LiftedMpc::new(Arc::new(timeless), MpcConfig::default()) {
            Err(MpcError::Core(CoreError::InvalidParameter { name, value, .. })) => {
                assert_eq!(name, "model sample time");
                assert!(value.total_cmp(&sample_time).is_eq(), "{value}");
            }
            other => panic!("{sample_time}: {other:?}"),
        }
    }

    // Requests, through the Planner trait (boxed errors).
    let mut planner = LiftedMpc::new(Arc::new(model), MpcConfig::default()).expect("valid");
    let reference = line_reference(0.0, 21, 5.0, 0.1);
    let good = vec![vec![0.0, 0.0, 0.0]];
    let previous = Command::new(5.0, 0.0);
    let nan_state = vec![vec![0.0, f64::NAN, 0.0]];
    let error = planner
        .plan(&request(&nan_state, &reference, 10, previous, None))
        .expect_err("non-finite state");
    assert!(matches!(
        downcast(&error),
        MpcError::Core(CoreError::NonFinite {
            what: "window output (index: the sample)",
            index: 0,
            ..
        })
    ));
    // A NaN in reference sample 3 is named as sample 3 (not as the component within it).
    let mut nan_reference = reference.clone();
    nan_reference[3].pose.yaw = f64::NAN;
    let error = planner
        .plan(&request(&good, &nan_reference, 10, previous, None))
        .expect_err("non-finite reference");
    assert!(
        matches!(
            downcast(&error),
            MpcError::Core(CoreError::NonFinite {
                what: "reference sample (index: the sample)",
                index: 3,
                ..
            })
        ),
        "{error}"
    );
    let short_state = vec![vec![0.0, 0.0]];
    let error = planner
        .plan(&request(&short_state, &reference, 10, previous, None))
        .expect_err("short state");
    assert!(matches!(
        downcast(&error),
        MpcError::Core(CoreError::Dimension {
            expected: 3,
            got: 2,
            ..
        })
    ));
    let error = planner
        .plan(&request(&good, &reference[..5], 10, previous, None))
        .expect_err("short reference");
    assert!(matches!(
        downcast(&error),
        MpcError::ReferenceTooShort { needed: 11, got: 5 }
    ));
    let error = planner
        .plan(&request(&good, &reference, 21, previous, None))
        .expect_err("horizon too long");
    assert!(matches!(
        downcast(&error),
        MpcError::HorizonOutOfRange {
            horizon: 21,
            max_horizon: 20
        }
    ));
    let error = planner
        .plan(&request(&good, &reference, 0, previous, None))
        .expect_err("horizon 0");
    assert!(matches!(
        downcast(&error),
        MpcError::HorizonOutOfRange { horizon: 0, .. }
    ));
    let error = planner
        .plan(&request(&good, &reference, 10, previous, Some(&[0.0, 0.0])))
        .expect_err("short disturbance");
    assert!(matches!(
        downcast(&error),
        MpcError::Core(CoreError::Dimension {
            what: "disturbance",
            ..
        })
    ));
    let error = planner
        .plan(&request(
            &good,
            &reference,
            10,
            Command::new(f64::INFINITY, 0.0),
            None,
        ))
        .expect_err("non-finite previous command");
    assert!(matches!(
        downcast(&error),
        MpcError::Core(CoreError::NonFinite {
            what: "previous command",
            ..
        })
    ));
}

#[test]
fn bad_slack_penalties_and_solver_settings_are_refused_by_the_qp() {
    // CondensedQp::new once took them unchecked: a negative linear penalty came back as
    // DualInfeasible, a NaN tolerance as Solved with a nonzero slack.
    let instance = random_instance(3);
    let build = |slack_penalty: SlackPenalty, settings: SolverSettings| {
        CondensedQp::new(&QpParameters {
            theta: instance.theta.as_ref(),
            n_out: 3,
            n_in: 2,
            output_weight: instance.q.as_ref(),
            terminal_weight: instance.p.as_ref(),
            input_weight: instance.r.as_ref(),
            rate_weight: Some(instance.s.as_ref()),
            magnitude: &instance.magnitude,
            rate_bounds: &instance.rate_bounds,
            terminal: Some(&instance.terminal),
            slack_penalty,
            settings,
        })
    };
    let penalty = SlackPenalty::default();
    let settings = SolverSettings::default();
    let cases = [
        (
            SlackPenalty {
                linear: f64::NAN,
                ..penalty
            },
            settings,
            "slack_penalty.linear",
            f64::NAN,
        ),
        (
            SlackPenalty {
                linear: -1.0,
                ..penalty
            },
            settings,
            "slack_penalty.linear",
            -1.0,
        ),
        (
            SlackPenalty {
                linear: 0.0,
                quadratic: 0.0,
                ..penalty
            },
            settings,
            "slack_penalty.linear",
            0.0,
        ),
        (
            SlackPenalty {
                quadratic: f64::INFINITY,
                ..penalty
            },
            settings,
            "slack_penalty.quadratic",
            f64::INFINITY,
        ),
        (
            SlackPenalty {
                tolerance: f64::NAN,
                ..penalty
            },
            settings,
            "slack_penalty.tolerance",
            f64::NAN,
        ),
        (
            penalty,
            SolverSettings {
                tol_feas: f64::NAN,
                ..settings
            },
            "solver.tol_feas",
            f64::NAN,
        ),
        (
            penalty,
            SolverSettings {
                max_step_fraction: 1.5,
                ..settings
            },
            "solver.max_step_fraction",
            1.5,
        ),
        (
            penalty,
            SolverSettings {
                max_iter: 0,
                ..settings
            },
            "solver.max_iter",
            0.0,
        ),
    ];
    for (slack_penalty, settings, field, bad) in cases {
        match build(slack_penalty, settings) {
            Err(error @ MpcError::Core(CoreError::InvalidParameter { name, value, .. })) => {
                assert_eq!(name, field, "{error}");
                assert!(value.total_cmp(&bad).is_eq(), "{error}");
                assert!(error.to_string().contains(field), "{error}");
            }
            other => panic!("{field} = {bad}: {other:?}"),
        }
    }
    // The defaults, and a quadratic penalty alone, build.
    assert!(build(penalty, settings).is_ok());
    let quadratic_only = SlackPenalty {
        linear: 0.0,
        quadratic: 10.0,
        ..penalty
    };
    assert!(build(quadratic_only, settings).is_ok());
}

/// A planner that succeeds on its first `successes` calls (with a fixed plan) and fails after.
struct FlakyPlanner {
    successes: usize,
    calls: usize,
    bounds: InputBounds,
}

impl Planner for FlakyPlanner {
    fn max_horizon(&self) -> usize {
        20
    }
    fn bounds(&self) -> InputBounds {
        self.bounds
    }
    fn plan(&mut self, _request: &PlanRequest<'_>) -> Result<Plan, DynError> {
        self.calls += 1;
        if self.calls > self.successes {
            return Err("solver exploded".into());
        }
        Ok(Plan {
            // Deliberately outside the bounds: the controller must clamp.
            commands: (0..3).map(|i| Command::new(20.0, 0.1 * i as f64)).collect(),
            predicted: vec![Pose::default(); 3],
            cost: 1.0,
            status: PlanStatus::Solved,
            method: SolveMethod::ActiveSet { iterations: 7 },
            solve_time: std::time::Duration::from_micros(1),
        })
    }
}

#[test]
fn controller_falls_back_and_keeps_inputs_inside_bounds() {
    let bounds = InputBounds {
        v_min: 0.0,
        v_max: 6.0,
        delta_max: 0.3,
        dv_max: Some(0.5),
        ddelta_max: Some(0.03),
    };
    let planner = FlakyPlanner {
        successes: 1,
        calls: 0,
        bounds,
    };
    let mut controller = periodic_mpc(planner, 20, 0).expect("valid horizon");
    let reference = line_reference(0.0, 21, 5.0, 0.1);
    // Far to the right of the line: the local law wants full left lock.
    let outputs = vec![vec![0.0, -10.0, 0.0]];
    let mut previous = Command::new(5.0, 0.0);
    let mut fallbacks = Vec::new();
    for step in 0..8 {
        let context = ControlContext {
            step,
            t: 0.1 * step as f64,
            window: window_at(&outputs),
            reference: &reference,
            disturbance: None,
            previous_command: previous,
        };
        let output = controller.control(&context);
        let command = output.command;
        assert!(bounds.contains(command, 1e-12), "step {step}: {command:?}");
        assert!((command.v - previous.v).abs() <= 0.5 + 1e-12);
        assert!((command.delta - previous.delta).abs() <= 0.03 + 1e-12);
        let solve = output.solve.expect("periodic MPC solves every step");
        if step == 0 {
            assert!(output.fallback.is_none());
            assert_eq!(solve.outcome, Ok(PlanStatus::Solved));
        } else {
            assert!(solve.outcome.is_err());
            fallbacks.push(output.fallback.expect("fallback reported"));
        }
        previous = command;
    }
    // Steps 1 and 2 use the rest of the stored plan, then the local law.
    assert!(matches!(fallbacks[0], Fallback::StoredPlan { step: 1, .. }));
    assert!(matches!(fallbacks[1], Fallback::StoredPlan { step: 2, .. }));
    assert!(matches!(fallbacks[2], Fallback::LocalLaw { .. }));
    assert!(matches!(fallbacks[6], Fallback::LocalLaw { .. }));
    assert!(matches!(
        fallbacks[2].cause(),
        FallbackCause::SolveFailed(SolveFailure::Planner(_))
    ));
    // The local law steers left at the rate bound.
    assert!(previous.delta > 0.1);

    // An empty reference still gives a bounded command.
    let context = ControlContext {
        step: 9,
        t: 0.9,
        window: window_at(&outputs),
        reference: &[],
        disturbance: None,
        previous_command: Command::new(f64::NAN, 0.0),
    };
    let output = controller.control(&context);
    assert!(bounds.contains(output.command, 1e-12));
    assert!(
        periodic_mpc(
            FlakyPlanner {
                successes: 0,
                calls: 0,
                bounds
            },
            21,
            0
        )
        .is_err()
    );
}

#[test]
fn periodic_mpc_passes_the_disturbance_to_the_planner() {
    let model = Arc::new(kinematic(Lifting::WorldPose));
    let planner = LiftedMpc::new(model.clone(), MpcConfig::default()).expect("valid");
    let mut direct = LiftedMpc::new(model, MpcConfig::default()).expect("valid");
    let history = planner.history();
    let mut controller = periodic_mpc(planner, 10, history).expect("valid");
    let reference = line_reference(0.0, 21, 5.0, 0.1);
    let outputs = vec![vec![0.0, 4.99, 0.0]];
    let d = [0.0, 0.02, 0.0];
    let output = controller.control(&ControlContext {
        step: 0,
        t: 0.0,
        window: window_at(&outputs),
        reference: &reference,
        disturbance: Some(&d),
        previous_command: Command::new(5.0, 0.0),
    });
    let with = direct
        .solve(&request(
            &outputs,
            &reference,
            10,
            Command::new(5.0, 0.0),
            Some(&d),
        ))
        .expect("plan");
    let without = direct
        .solve(&request(
            &outputs,
            &reference,
            10,
            Command::new(5.0, 0.0),
            None,
        ))
        .expect("plan");
    assert_eq!(output.command, with.commands[0]);
    assert!((with.commands[0].delta - without.commands[0].delta).abs() > 1e-4);
    assert_eq!(controller.name(), "mpc");
    assert_eq!(
        output.solve.expect("solve").reason,
        tracking_core::SolveReason::Initial
    );
}

#[test]
fn public_types_are_send() {
    fn send<T: Send>() {}
    fn send_sync<T: Send + Sync>() {}
    send::<LiftedMpc>();
    send::<PeriodicMpc<LiftedMpc>>();
    send_sync::<MpcError>();
    send_sync::<MpcConfig>();
}

/// The error of [`LiftRefusing`]'s lift, a type of its own as a model crate's would be.
#[derive(Debug, PartialEq)]
struct WindowRefused {
    samples: usize,
}

impl std::fmt::Display for WindowRefused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "window of {} samples refused", self.samples)
    }
}

impl std::error::Error for WindowRefused {}

/// A model whose lift always fails (its matrices are the kinematic line model's).
struct LiftRefusing(MatrixModel);

impl tracking_core::Model for LiftRefusing {
    fn sample_time(&self) -> f64 {
        self.0.sample_time()
    }
    fn output_dim(&self) -> usize {
        self.0.output_dim()
    }
    fn input_dim(&self) -> usize {
        self.0.input_dim()
    }
    fn history(&self) -> usize {
        self.0.history()
    }
    fn predict(
        &self,
        window: Window<'_>,
        future_inputs: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, DynError> {
        self.0.predict(window, future_inputs)
    }
}

impl tracking_core::LiftedModel for LiftRefusing {
    fn a(&self) -> faer::MatRef<'_, f64> {
        self.0.a()
    }
    fn b(&self) -> faer::MatRef<'_, f64> {
        self.0.b()
    }
    fn c(&self) -> faer::MatRef<'_, f64> {
        self.0.c()
    }
    fn input_transform(&self) -> InputTransform {
        self.0.input_transform()
    }
    fn lift(&self, window: Window<'_>) -> Result<tracking_core::LiftedState, DynError> {
        Err(Box::new(WindowRefused {
            samples: window.outputs.len(),
        }))
    }
}

#[test]
fn a_failed_lift_carries_the_models_own_error() {
    let model = LiftRefusing(kinematic_linearisation(5.0, 2.6, 0.1, Lifting::WorldPose));
    let mut planner = LiftedMpc::new(Arc::new(model), MpcConfig::default()).expect("valid");
    let reference = line_reference(0.0, 21, 5.0, 0.1);
    let outputs = vec![vec![0.0, 0.0, 0.0]];
    let error = planner
        .plan(&request(
            &outputs,
            &reference,
            10,
            Command::new(5.0, 0.0),
            None,
        ))
        .expect_err("the lift fails");
    let MpcError::Lift(failure) = downcast(&error) else {
        panic!("not a lift failure: {error}");
    };
    assert_eq!(
        failure.error().downcast_ref::<WindowRefused>(),
        Some(&WindowRefused { samples: 1 })
    );
    assert_eq!(
        error.to_string(),
        "lifting failed: window of 1 samples refused"
    );
    // Equal to itself, and to a failure that says the same (the shared error relies on it).
    assert_eq!(failure, &failure.clone());
}
