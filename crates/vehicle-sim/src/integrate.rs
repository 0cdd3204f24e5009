//! Fixed-step fourth-order Runge-Kutta with the input held over each step.

/// One classical RK4 step of `x' = f(t, x)` from `(t, x)` over `h`.
pub fn rk4_step<const N: usize>(
    f: &impl Fn(f64, &[f64; N]) -> [f64; N],
    t: f64,
    x: &[f64; N],
    h: f64,
) -> [f64; N] {
    let shifted = |base: &[f64; N], k: &[f64; N], scale: f64| {
        let mut out = *base;
        for i in 0..N {
            out[i] += scale * k[i];
        }
        out
    };
    let k1 = f(t, x);
    let k2 = f(t + 0.5 * h, &shifted(x, &k1, 0.5 * h));
    let k3 = f(t + 0.5 * h, &shifted(x, &k2, 0.5 * h));
    let k4 = f(t + h, &shifted(x, &k3, h));
    let mut out = *x;
    for i in 0..N {
        out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    out
}

/// Integrates `x' = f(t, x)` from `t0` over `duration` with RK4 sub-steps no longer than
/// `max_step(x)` (evaluated before each sub-step, so the step can shrink where the dynamics are
/// stiff). The last sub-step is shortened to land exactly on `t0 + duration`.
pub fn integrate<const N: usize>(
    f: &impl Fn(f64, &[f64; N]) -> [f64; N],
    max_step: &impl Fn(&[f64; N]) -> f64,
    t0: f64,
    x0: &[f64; N],
    duration: f64,
) -> [f64; N] {
    let mut x = *x0;
    let mut elapsed = 0.0;
    // Equal sub-steps when the limit is uniform, so results do not depend on rounding of a
    // running sum; the adaptive limit only ever shortens them.
    while duration - elapsed > 1e-12 * duration.max(1.0) {
        let remaining = duration - elapsed;
        let limit = max_step(&x).max(1e-6);
        let pieces = (remaining / limit).ceil().max(1.0);
        let h = remaining / pieces;
        x = rk4_step(f, t0 + elapsed, &x, h);
        elapsed += h;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rk4_is_exact_for_cubic_in_time() {
        // x' = 3 t^2 has x(t) = t^3; RK4 integrates polynomials of degree <= 3 in t exactly.
        let f = |t: f64, _x: &[f64; 1]| [3.0 * t * t];
        let x = integrate(&f, &|_| 0.3, 0.0, &[0.0], 2.0);
        assert!((x[0] - 8.0).abs() < 1e-12);
    }

    #[test]
    fn exponential_decay_matches_closed_form() {
        let f = |_t: f64, x: &[f64; 1]| [-2.0 * x[0]];
        let x = integrate(&f, &|_| 0.01, 0.0, &[1.0], 1.0);
        assert!((x[0] - (-2.0f64).exp()).abs() < 1e-9);
    }
}
