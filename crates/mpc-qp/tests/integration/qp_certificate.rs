//! Property test of the dual active-set solver of `CondensedQp`: on 10,000 random instances
//! (random models, weights, references, magnitude and rate bounds, horizons 1 to 30, terminal
//! cones with and without an active slack) every point it returns satisfies the KKT conditions
//! of the full problem, rebuilt here from its definition, and its objective matches clarabel's.

use crate::support;
use faer::{Mat, Side};
use mpc_qp::{
    ActiveSetStop, CondensedQp, QpInput, QpParameters, QpSolution, SlackPenalty, SolverSettings,
    TerminalSet,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tracking_core::LinearInputConstraint;

/// One random QP: everything `CondensedQp::new` and `solve` take.
struct Instance {
    horizon: usize,
    n_in: usize,
    n_out: usize,
    theta: Mat<f64>,
    q: Mat<f64>,
    p: Mat<f64>,
    r: Mat<f64>,
    s: Option<Mat<f64>>,
    magnitude: Vec<LinearInputConstraint>,
    rate_bounds: Vec<Option<f64>>,
    terminal: Option<TerminalSet>,
    penalty: SlackPenalty,
    free: Vec<f64>,
    reference_outputs: Vec<f64>,
    reference_inputs: Vec<f64>,
    previous: Vec<f64>,
}

fn random_instance(seed: u64) -> Instance {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let horizon = 1 + (seed % 30) as usize;
    let n_in = rng.random_range(1..=2);
    let n_out = rng.random_range(2..=3);
    let n_lift = n_out + 2;
    let a = Mat::from_fn(n_lift, n_lift, |i, j| {
        (if i == j { 0.95 } else { 0.0 }) + rng.random_range(-0.1..0.1)
    });
    let b = Mat::from_fn(n_lift, n_in, |_, _| rng.random_range(-0.3..0.3));
    let c = Mat::from_fn(n_out, n_lift, |_, _| rng.random_range(-1.0..1.0));
    let theta = support::linear_prediction(&a, &b, &c, horizon)
        .theta(horizon)
        .to_owned();
    // A box per input and, on half the instances, one general row; the previous input lies
    // inside every row, so holding it is feasible and so is the problem.
    let lower: Vec<f64> = (0..n_in).map(|_| rng.random_range(-2.0..-0.2)).collect();
    let upper: Vec<f64> = (0..n_in).map(|_| rng.random_range(0.2..2.0)).collect();
    let previous: Vec<f64> = (0..n_in)
        .map(|j| 0.8 * rng.random_range(lower[j]..upper[j]))
        .collect();
    let mut magnitude = Vec::new();
    for j in 0..n_in {
        let unit = |sign: f64| (0..n_in).map(|k| if k == j { sign } else { 0.0 }).collect();
        magnitude.push(LinearInputConstraint {
            coefficients: unit(1.0),
            upper: upper[j],
        });
        magnitude.push(LinearInputConstraint {
            coefficients: unit(-1.0),
            upper: -lower[j],
        });
    }
    if rng.random_bool(0.5) {
        let coefficients: Vec<f64> = (0..n_in).map(|_| rng.random_range(-1.0..1.0)).collect();
        let at_previous: f64 = coefficients.iter().zip(&previous).map(|(a, b)| a * b).sum();
        magnitude.push(LinearInputConstraint {
            coefficients,
            upper: at_previous + rng.random_range(0.05..1.0),
        });
    }
    let rate_bounds = (0..n_in)
        .map(|_| rng.random_bool(0.8).then(|| rng.random_range(0.05..0.5)))
        .collect();
    let p = support::random_spd(&mut rng, n_out, 0.2);
    let terminal = rng.random_bool(0.8).then(|| TerminalSet {
        factor_transpose: p.llt(Side::Lower).expect("spd").L().transpose().to_owned(),
        radius: rng.random_range(0.01..1.0),
    });
    let penalty = SlackPenalty {
        linear: rng.random_range(1.0..1e3),
        quadratic: if rng.random_bool(0.7) {
            0.0
        } else {
            rng.random_range(0.1..100.0)
        },
        tolerance: 1e-6,
    };
    let q = support::random_spd(&mut rng, n_out, 0.05);
    let r = support::random_spd(&mut rng, n_in, 0.1);
    let s = rng
        .random_bool(0.5)
        .then(|| support::random_spd(&mut rng, n_in, 0.0));
    let spread = rng.random_range(0.1..3.0);
    Instance {
        horizon,
        n_in,
        n_out,
        theta,
        q,
        p,
        r,
        s,
        magnitude,
        rate_bounds,
        terminal,
        penalty,
        free: (0..n_out * horizon)
            .map(|_| rng.random_range(-spread..spread))
            .collect(),
        reference_outputs: (0..n_out * horizon)
            .map(|_| rng.random_range(-spread..spread))
            .collect(),
        reference_inputs: (0..n_in * horizon)
            .map(|k| rng.random_range(lower[k % n_in]..upper[k % n_in]))
            .collect(),
        previous,
    }
}

fn build(instance: &Instance) -> CondensedQp {
    build_with(instance, SolverSettings::default())
}

fn build_with(instance: &Instance, settings: SolverSettings) -> CondensedQp {
    CondensedQp::new(&QpParameters {
        theta: instance.theta.as_ref(),
        n_out: instance.n_out,
        n_in: instance.n_in,
        output_weight: instance.q.as_ref(),
        terminal_weight: instance.p.as_ref(),
        input_weight: instance.r.as_ref(),
        rate_weight: instance.s.as_ref().map(|s| s.as_ref()),
        magnitude: &instance.magnitude,
        rate_bounds: &instance.rate_bounds,
        terminal: instance.terminal.as_ref(),
        slack_penalty: instance.penalty,
        settings,
    })
    .expect("valid qp")
}

fn input_of(instance: &Instance) -> QpInput<'_> {
    QpInput {
        free_response: &instance.free,
        reference_outputs: &instance.reference_outputs,
        reference_inputs: &instance.reference_inputs,
        previous_input: &instance.previous,
    }
}

/// The problem rebuilt from its definition: `f(U, sigma) = U'HU + 2g'U + linear sigma +
/// quadratic sigma^2`, the polyhedral rows `a_r' U <= b_r` in the documented order, and the
/// cone residual `r(U) = M U + c`.
struct Dense {
    n_u: usize,
    h: Vec<f64>,
    g: Vec<f64>,
    rows: Vec<(Vec<f64>, f64)>,
    cone: Option<(Vec<f64>, Vec<f64>, f64)>,
}

fn dense(instance: &Instance) -> Dense {
    let (n_in, n_out, horizon) = (instance.n_in, instance.n_out, instance.horizon);
    let n_u = n_in * horizon;
    let n_y = n_out * horizon;
    let theta = &instance.theta;
    let weight = |i: usize| {
        if i + 1 == horizon {
            &instance.p
        } else {
            &instance.q
        }
    };
    // Qbar Theta and Qbar (Y_free - Y_r).
    let mut weighted = vec![0.0; n_y * n_u];
    let mut weighted_offset = vec![0.0; n_y];
    for i in 0..horizon {
        let w = weight(i);
        for a in 0..n_out {
            for b in 0..n_out {
                let row = i * n_out + b;
                for c in 0..n_u {
                    weighted[(i * n_out + a) * n_u + c] += w[(a, b)] * theta[(row, c)];
                }
                weighted_offset[i * n_out + a] +=
                    w[(a, b)] * (instance.free[row] - instance.reference_outputs[row]);
            }
        }
    }
    let mut h = vec![0.0; n_u * n_u];
    let mut g = vec![0.0; n_u];
    for c in 0..n_u {
        for d in 0..n_u {
            h[c * n_u + d] = (0..n_y)
                .map(|k| theta[(k, c)] * weighted[k * n_u + d])
                .sum();
        }
        g[c] = (0..n_y).map(|k| theta[(k, c)] * weighted_offset[k]).sum();
    }
    for i in 0..horizon {
        for a in 0..n_in {
            for b in 0..n_in {
                h[(i * n_in + a) * n_u + i * n_in + b] += instance.r[(a, b)];
                g[i * n_in + a] -= instance.r[(a, b)] * instance.reference_inputs[i * n_in + b];
            }
        }
    }
    // The rate term sum_i ||u(i) - u(i-1)||_S^2 with u(-1) the previous input.
    if let Some(s) = &instance.s {
        for i in 0..horizon {
            for a in 0..n_in {
                for b in 0..n_in {
                    let (ia, ib) = (i * n_in + a, i * n_in + b);
                    h[ia * n_u + ib] += s[(a, b)];
                    if i > 0 {
                        let (pa, pb) = ((i - 1) * n_in + a, (i - 1) * n_in + b);
                        h[pa * n_u + pb] += s[(a, b)];
                        h[ia * n_u + pb] -= s[(a, b)];
                        h[pa * n_u + ib] -= s[(a, b)];
                    } else {
                        g[ia] -= s[(a, b)] * instance.previous[b];
                    }
                }
            }
        }
    }
    let mut rows = Vec::new();
    for i in 0..horizon {
        for constraint in &instance.magnitude {
            let mut a = vec![0.0; n_u];
            a[i * n_in..(i + 1) * n_in].copy_from_slice(&constraint.coefficients);
            rows.push((a, constraint.upper));
        }
    }
    for i in 0..horizon {
        for (j, bound) in instance.rate_bounds.iter().enumerate() {
            let Some(bound) = *bound else { continue };
            for sign in [1.0, -1.0] {
                let mut a = vec![0.0; n_u];
                a[i * n_in + j] = sign;
                let b = if i > 0 {
                    a[(i - 1) * n_in + j] = -sign;
                    bound
                } else {
                    bound + sign * instance.previous[j]
                };
                rows.push((a, b));
            }
        }
    }
    let cone = instance.terminal.as_ref().map(|set| {
        let last = (horizon - 1) * n_out;
        let lt = &set.factor_transpose;
        let mut m = vec![0.0; n_out * n_u];
        let mut c = vec![0.0; n_out];
        for k in 0..n_out {
            for j in 0..n_out {
                for col in 0..n_u {
                    m[k * n_u + col] += lt[(k, j)] * theta[(last + j, col)];
                }
                c[k] +=
                    lt[(k, j)] * (instance.free[last + j] - instance.reference_outputs[last + j]);
            }
        }
        (m, c, set.radius)
    });
    Dense {
        n_u,
        h,
        g,
        rows,
        cone,
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

impl Dense {
    /// The two solutions' objectives agree to `1e-9` relative.
    fn assert_same_objective(
        &self,
        (a, b): (&QpSolution, &QpSolution),
        penalty: SlackPenalty,
        context: &str,
    ) {
        let (a, b) = (self.objective(a, penalty), self.objective(b, penalty));
        assert!(
            (a - b).abs() < 1e-9 * b.abs().max(1.0),
            "{context}: {a} and {b}"
        );
    }

    fn objective(&self, solution: &QpSolution, penalty: SlackPenalty) -> f64 {
        self.objective_at(&solution.inputs, solution.slack, penalty)
    }

    fn objective_at(&self, u: &[f64], slack: f64, penalty: SlackPenalty) -> f64 {
        let hu: Vec<f64> = (0..self.n_u)
            .map(|i| dot(&self.h[i * self.n_u..(i + 1) * self.n_u], u))
            .collect();
        dot(u, &hu)
            + 2.0 * dot(&self.g, u)
            + penalty.linear * slack
            + penalty.quadratic * slack * slack
    }

    /// The KKT conditions at `solution` (duals in clarabel's convention, see
    /// `ConstraintLayout`) to `1e-6`: stationarity relative to the largest gradient entry,
    /// primal feasibility of every row and the cone, dual feasibility, complementarity
    /// relative to the largest multiplier. Returns whether the cone is active (`t > 0`) and
    /// whether a rate row is.
    fn check_kkt(
        &self,
        seed: u64,
        solution: &QpSolution,
        penalty: SlackPenalty,
        rate_rows: std::ops::Range<usize>,
    ) -> (bool, bool) {
        let n = self.n_u;
        let u = &solution.inputs;
        let sigma = solution.slack;
        let n_rows = self.rows.len();
        assert_eq!(
            solution.duals.len(),
            n_rows + self.cone.as_ref().map_or(0, |(_, c, _)| 2 + c.len()),
            "seed {seed}: dual layout"
        );
        let mut stationarity: Vec<f64> = (0..n)
            .map(|i| 2.0 * dot(&self.h[i * n..(i + 1) * n], u) + 2.0 * self.g[i])
            .collect();
        let scale = 1.0 + stationarity.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let dual_scale = 1.0 + solution.duals.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let mut complementarity = 0.0;
        for (r, (a, b)) in self.rows.iter().enumerate() {
            let nu = solution.duals[r];
            for i in 0..n {
                stationarity[i] += nu * a[i];
            }
            let slack = b - dot(a, u);
            assert!(slack > -1e-6, "seed {seed}: row {r} violated by {}", -slack);
            assert!(nu >= 0.0, "seed {seed}: multiplier {r} = {nu}");
            complementarity += slack * nu;
        }
        let mut cone_active = false;
        if let Some((m, c, radius)) = &self.cone {
            let z_slack = solution.duals[n_rows];
            let t = solution.duals[n_rows + 1];
            let w = &solution.duals[n_rows + 2..];
            let sigma_stationarity = penalty.linear + 2.0 * penalty.quadratic * sigma - z_slack - t;
            assert!(
                sigma_stationarity.abs() < 1e-6 * scale.max(penalty.linear),
                "seed {seed}: slack stationarity {sigma_stationarity}"
            );
            assert!(sigma > -1e-9 && z_slack >= -1e-9, "seed {seed}: slack sign");
            let residual: Vec<f64> = (0..c.len())
                .map(|k| c[k] + dot(&m[k * n..(k + 1) * n], u))
                .collect();
            let residual_norm = dot(&residual, &residual).sqrt();
            assert!(
                residual_norm <= radius + sigma + 1e-6,
                "seed {seed}: terminal cone violated, {residual_norm} > {radius} + {sigma}"
            );
            let w_norm = dot(w, w).sqrt();
            assert!(
                w_norm <= t + 1e-6 * dual_scale,
                "seed {seed}: dual cone violated"
            );
            for (k, wk) in w.iter().enumerate() {
                for i in 0..n {
                    stationarity[i] -= wk * m[k * n + i];
                }
            }
            complementarity += sigma * z_slack + (radius + sigma) * t + dot(&residual, w);
            cone_active = t > 1e-9;
        }
        for (i, value) in stationarity.iter().enumerate() {
            assert!(
                value.abs() < 1e-6 * scale,
                "seed {seed}: stationarity {i} = {value} (scale {scale})"
            );
        }
        assert!(
            complementarity.abs() < 1e-6 * dual_scale,
            "seed {seed}: s'z = {complementarity}, largest dual {dual_scale}"
        );
        let rate_active = rate_rows.into_iter().any(|r| solution.duals[r] > 1e-9);
        (cone_active, rate_active)
    }
}

#[test]
fn ten_thousand_random_instances_are_certified_and_match_clarabel() {
    let instances = 10_000;
    let mut certified = 0;
    let mut stops = Vec::new();
    let (mut cone_active, mut rate_active, mut with_slack) = (0, 0, 0);
    let mut largest_gap = 0.0_f64;
    for seed in 0..instances {
        let instance = random_instance(seed);
        let problem = dense(&instance);
        let mut qp = build(&instance);
        let rate_rows = qp.layout().rate.clone();
        // Cold start: no earlier solve on this problem.
        let solution = match qp
            .solve_active_set(&input_of(&instance))
            .expect("valid input")
        {
            Ok(solution) => solution,
            Err(stop) => {
                stops.push((seed, stop));
                continue;
            }
        };
        certified += 1;
        let (cone, rate) = problem.check_kkt(seed, &solution, instance.penalty, rate_rows);
        cone_active += usize::from(cone);
        rate_active += usize::from(rate);
        with_slack += usize::from(solution.slack > 1e-6);
        // clarabel on the same problem: the objectives agree to clarabel's accuracy. clarabel
        // solves for the deviation from the reference inputs, so its relative gap tolerance
        // (1e-8) applies to `f(U) - f(U_r)`; the scale is the larger of that and `|f(U)|`.
        let reference = qp
            .solve_with_solver(&input_of(&instance))
            .expect("clarabel");
        let (mine, theirs) = (
            problem.objective(&solution, instance.penalty),
            problem.objective(&reference, instance.penalty),
        );
        let at_reference = problem.objective_at(&instance.reference_inputs, 0.0, instance.penalty);
        let scale = mine.abs().max((at_reference - mine).abs()).max(1.0);
        let gap = (mine - theirs) / scale;
        largest_gap = largest_gap.max(gap.abs());
        assert!(
            gap.abs() < 1e-6,
            "seed {seed}: active set {mine} (slack {}), clarabel {theirs} ({:?}, slack {})",
            solution.slack,
            reference.status,
            reference.slack
        );
    }
    println!(
        "{certified} of {instances} certified cold; cone active {cone_active}, slack {with_slack}, \
         rate rows active {rate_active}; largest relative objective gap {largest_gap:.2e}; \
         stops {stops:?}"
    );
    // Every feasible instance is solvable: the solver is complete, so a stop is a defect
    // (its iteration limit is far above the iterations these sizes need).
    assert!(stops.is_empty(), "stops: {stops:?}");
    // The instances exercise what they claim to.
    assert!(
        cone_active > instances as usize / 4,
        "cone active {cone_active}"
    );
    assert!(with_slack > instances as usize / 20, "slack {with_slack}");
    assert!(
        rate_active > instances as usize / 4,
        "rates active {rate_active}"
    );
}

#[test]
fn warm_starts_from_wrong_and_shifted_sets_reach_the_same_optimum() {
    // A sequence of perturbed problems on one QP: each solve starts from the previous active
    // set shifted by one step (the periodic guess), from a stored set shifted by 3 steps, or
    // from every row (a wrong guess); all certify the optimum of a cold solve.
    for seed in 0..200 {
        let mut instance = random_instance(seed);
        let mut qp = build(&instance);
        let mut cold = build(&instance);
        let mut rng = ChaCha8Rng::seed_from_u64(seed + 1_000_000);
        let mut stored = qp.active_set();
        for step in 0..6 {
            for value in &mut instance.free {
                *value += rng.random_range(-0.2..0.2);
            }
            match step % 3 {
                0 => {}
                1 => qp.warm_start(&stored.shifted(3)),
                _ => {
                    let all: Vec<usize> = (0..qp.layout().rate.end).collect();
                    qp.set_active_set_guess(&all);
                }
            }
            let warm = qp.solve_active_set(&input_of(&instance)).expect("input");
            let reference = cold.solve_active_set(&input_of(&instance)).expect("input");
            cold.set_active_set_guess(&[]);
            let (Ok(warm), Ok(reference)) = (warm.clone(), reference.clone()) else {
                panic!(
                    "seed {seed} step {step}: not certified: {:?} {:?}",
                    warm.err(),
                    reference.err()
                );
            };
            let problem = dense(&instance);
            problem.check_kkt(seed, &warm, instance.penalty, qp.layout().rate.clone());
            problem.assert_same_objective(
                (&warm, &reference),
                instance.penalty,
                &format!("seed {seed} step {step}: warm against cold"),
            );
            stored = qp.active_set();
        }
    }
}

#[test]
fn an_iteration_limit_hands_over_to_clarabel_and_says_so() {
    // Seed 29 (N = 30) needs more than one iteration; with a limit of 1 the solve still
    // returns clarabel's optimum and records why.
    let instance = random_instance(29);
    let mut limited = build_with(
        &instance,
        SolverSettings {
            active_set_steps: 1,
            ..SolverSettings::default()
        },
    );
    let solution = limited.solve(&input_of(&instance)).expect("solved");
    assert_eq!(solution.path, mpc_qp::SolvePath::InteriorPoint);
    assert_eq!(
        solution.active_set_stop,
        Some(ActiveSetStop::IterationLimit)
    );
    dense(&instance).check_kkt(
        29,
        &solution,
        instance.penalty,
        limited.layout().rate.clone(),
    );
}

#[test]
fn a_bounded_solve_stops_at_its_limit_and_the_next_attempt_goes_on_from_its_rows() {
    // Without clarabel, a solve that needs more than the limit is an error naming the stop;
    // `active_set()` then holds the rows it stopped at, and attempts started from them reach
    // the unbounded solve's optimum (its KKT point and objective) in about the iterations one
    // attempt from scratch needs.
    let mut checked = 0;
    for seed in 0..400 {
        let instance = random_instance(seed);
        let input = input_of(&instance);
        let mut unbounded = build(&instance);
        unbounded.set_active_set_guess(&[]);
        let reference = unbounded.solve(&input).expect("solved");
        let mpc_qp::SolvePath::ActiveSet { steps: cold_steps } = reference.path else {
            continue;
        };
        if cold_steps < 6 {
            continue;
        }
        let limit = cold_steps / 2;
        let mut bounded = build_with(
            &instance,
            SolverSettings {
                active_set_steps: limit,
                interior_point_fallback: false,
                ..SolverSettings::default()
            },
        );
        bounded.set_active_set_guess(&[]);
        assert_eq!(
            bounded.solve(&input).err(),
            Some(mpc_qp::MpcError::ActiveSetStopped {
                stop: ActiveSetStop::IterationLimit,
                limit
            }),
            "seed {seed}: {cold_steps} iterations needed, limit {limit}"
        );
        let mut spent = limit;
        let solution = loop {
            bounded.warm_start(&bounded.active_set());
            match bounded.solve(&input) {
                Ok(solution) => break solution,
                Err(mpc_qp::MpcError::ActiveSetStopped { .. }) => spent += limit,
                Err(other) => panic!("seed {seed}: {other}"),
            }
            assert!(spent < 4 * cold_steps, "seed {seed}: no progress");
        };
        let mpc_qp::SolvePath::ActiveSet { steps } = solution.path else {
            panic!("seed {seed}: {:?}", solution.path);
        };
        spent += steps;
        let problem = dense(&instance);
        problem.check_kkt(
            seed,
            &solution,
            instance.penalty,
            bounded.layout().rate.clone(),
        );
        problem.assert_same_objective(
            (&solution, &reference),
            instance.penalty,
            &format!("seed {seed}: bounded against unbounded"),
        );
        // Over these instances the attempts took at most 1.3 times one attempt's iterations
        // (321 of 324 no more): the rows entering again at zero multipliers cost little. An
        // attempt that forgot them would start over and never finish within half the need.
        assert!(
            2 * spent <= 3 * cold_steps,
            "seed {seed}: {spent} iterations over the attempts against {cold_steps} in one"
        );
        checked += 1;
    }
    assert!(
        checked >= 20,
        "only {checked} instances needed 6 or more iterations"
    );
}

#[test]
fn a_bounded_solver_needs_an_iteration_limit_and_unknown_solver_keys_are_refused() {
    let off: mpc_qp::MpcConfig =
        toml::from_str("[solver]\nactive_set_steps = 0\ninterior_point_fallback = false\n")
            .expect("parses");
    let error = off.validate(3, 2).expect_err("no solver would run");
    assert!(
        error.to_string().contains("solver.active_set_steps"),
        "{error}"
    );
    let unknown: Result<mpc_qp::MpcConfig, _> = toml::from_str("[solver]\nactive_set_step = 20\n");
    let message = unknown.expect_err("a misspelt key").to_string();
    assert!(message.contains("active_set_step"), "{message}");
}
