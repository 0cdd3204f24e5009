//! Stability-constrained fits: `A` made Schur-stable (`rho(A) <= 1`) in a partial real Schur
//! form that keeps the coupling of near-defective eigenvalues, then the input terms refitted
//! with that `A` held fixed.
//!
//! Why a Schur form and not rank-one eigenvector corrections: a lifting in the frame of the
//! current pose integrates (lateral position <- heading <- turn command), so the true linear
//! part has a defective eigenvalue 1 (a Jordan chain), which least squares splits into a pair
//! `1 +- eps` with `eps ~ sqrt(perturbation)`. Moving only the outer eigenvalue along its
//! near-parallel eigenvectors breaks the chain; setting the outer one and its split partners
//! to 1 in an orthonormal (Schur) basis keeps the coupling, so `A` keeps the integrator.

use crate::error::KoopmanError;
use crate::regression::{Regression, spectral_radius, state_matrix};
use faer::{Mat, MatRef, Side, c64};
use serde::{Deserialize, Serialize};

/// Shifts tried, smallest first: the moved eigenvalues are put at `1 - shift`. A Jordan chain
/// of length `k` at exactly 1 computes as `1 +- eps_machine^(1/k)` (about `1 +- 1e-8` for
/// `k = 2`, `1 +- 5e-6` for `k = 3`), so the stored `A` would not compute as stable; the
/// smallest shift whose result computes with `rho <= 1 - shift / 2` is kept (the round-off
/// scatter of the chain then stays within half the shift, so the exact spectrum of the stored
/// matrix is inside the disc too). Over a 20-step horizon a shift of `1e-5` scales a mode by
/// `0.9998`.
pub const STABILITY_SHIFTS: [f64; 6] = [1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4];

/// Largest number of split partners tried (eigenvalues nearest to 1 set to `1 - shift` with
/// the unstable ones): a defective eigenvalue of multiplicity `k` splits into `k` eigenvalues,
/// and the pose-frame liftings have chains of length 2 to 3 (position, heading, constant).
pub const MAX_PARTNERS: usize = 8;

/// What a stability-constrained fit did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StabilityReport {
    /// Spectral radius of the unconstrained `A`.
    pub radius_before: f64,
    /// Spectral radius of the stored, constrained `A` (computed on the stored matrix).
    pub radius_after: f64,
    /// Relative one-step residual `||Y - Phi K|| / ||Y||` of the unconstrained fit.
    pub residual_before: f64,
    /// The same residual of the constrained fit (on the training pairs).
    pub residual_after: f64,
    /// Eigenvalues outside the unit circle moved onto modulus `1 - shift` (arguments kept).
    pub unstable_moved: usize,
    /// Stable eigenvalues nearest to 1 set to `1 - shift` with them (the split partners; the
    /// count that gave the smallest one-step residual among `0..=MAX_PARTNERS`).
    pub partners: usize,
    /// The shift used (one of [`STABILITY_SHIFTS`], or [`CONSTRAINED_LS_MARGIN`] for the
    /// constrained least squares; 0 when `A` was stable as fitted).
    pub shift: f64,
    /// Gain constraints added by constraint generation (0 for the Schur projection).
    #[serde(default)]
    pub constraints: usize,
    /// Steps of the linearised-radius continuation past the first stable iterate
    /// ([`constrained_optimum`]; 0 for the other options, and then not written, so the
    /// description of a model fitted by them is unchanged).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub linearised_steps: usize,
}

/// `skip_serializing_if` of a count that is absent when zero.
fn is_zero(count: &usize) -> bool {
    *count == 0
}

impl StabilityReport {
    /// The report of a least-squares fit that was already stable and is kept as it is; for a
    /// constrained fit, the fields its method did not change (see [`replace_fit`]).
    fn unchanged(radius: f64, residual: f64) -> Self {
        Self {
            radius_before: radius,
            radius_after: radius,
            residual_before: residual,
            residual_after: residual,
            unstable_moved: 0,
            partners: 0,
            shift: 0.0,
            constraints: 0,
            linearised_steps: 0,
        }
    }
}

/// The quadratic form of a least-squares problem `min (1/N) ||Y - Phi K||^2 + lambda ||K||^2`:
/// `G = Phi' Phi`, `V = Phi' Y`, `||Y||^2` and `N`, from which a fit with some rows of `K`
/// held fixed is solved without the data.
#[derive(Debug, Clone)]
pub(crate) struct Gram {
    pub(crate) g: Mat<f64>,
    pub(crate) v: Mat<f64>,
    pub(crate) targets_squared: f64,
    pub(crate) samples: usize,
}

impl Gram {
    /// The form from the triangular factor `[R11 R12]` of `[Phi | Y]` (`Q' Phi = R11`,
    /// `Q' Y = [R12; E]`): `G = R11' R11`, `V = R11' R12`.
    pub(crate) fn from_triangular(
        r11: MatRef<'_, f64>,
        r12: MatRef<'_, f64>,
        targets_squared: f64,
        samples: usize,
    ) -> Self {
        Self {
            g: r11.transpose() * r11,
            v: r11.transpose() * r12,
            targets_squared,
            samples,
        }
    }

    /// Relative residual `||Y - Phi K|| / ||Y||` of coefficients `K`.
    pub(crate) fn relative_residual(&self, k: MatRef<'_, f64>) -> f64 {
        let gk = &self.g * k;
        let mut cross = 0.0;
        let mut quadratic = 0.0;
        for j in 0..k.ncols() {
            for i in 0..k.nrows() {
                cross += k[(i, j)] * self.v[(i, j)];
                quadratic += k[(i, j)] * gk[(i, j)];
            }
        }
        let residual2 = (self.targets_squared - 2.0 * cross + quadratic).max(0.0);
        if self.targets_squared > 0.0 {
            (residual2 / self.targets_squared).sqrt()
        } else {
            0.0
        }
    }

    /// The rows `n..p` of `K` (the input terms) refitted with rows `0..n` fixed to `a'`:
    /// `(G_ff + N lambda I) K_f = V_f - G_fz A'`.
    fn refit_free_rows(&self, a: MatRef<'_, f64>, ridge: f64) -> Result<Mat<f64>, KoopmanError> {
        let n = a.nrows();
        let p = self.g.nrows();
        let free = p - n;
        let mut coefficients = Mat::<f64>::zeros(p, n);
        coefficients
            .as_mut()
            .subrows_mut(0, n)
            .copy_from(a.transpose());
        if free == 0 {
            return Ok(coefficients);
        }
        let mut g_ff = self.g.submatrix(n, n, free, free).to_owned();
        for i in 0..free {
            g_ff[(i, i)] += self.samples as f64 * ridge;
        }
        let rhs = self.v.subrows(n, free) - self.g.submatrix(n, 0, free, n) * a.transpose();
        let llt = g_ff.llt(Side::Lower).map_err(|_| KoopmanError::Numerical {
            what: "cholesky of the input terms' normal equations with A fixed",
        })?;
        use faer::linalg::solvers::Solve;
        coefficients
            .as_mut()
            .subrows_mut(n, free)
            .copy_from(llt.solve(&rhs));
        Ok(coefficients)
    }
}

/// A partial real Schur form `A = Q T Q'` (orthonormal `Q`) whose leading diagonal blocks
/// hold chosen eigenvalues, one `1 x 1` block per real eigenvalue and one `2 x 2` block per
/// complex pair, with `T` block upper triangular below them.
#[derive(Debug, Clone)]
pub struct PartialSchur {
    /// The orthonormal basis.
    pub q: Mat<f64>,
    /// `Q' A Q`, exactly zero below the leading blocks.
    pub t: Mat<f64>,
    /// `(start, size)` of each leading block, in the order the eigenvalues were asked for.
    pub blocks: Vec<(usize, usize)>,
}

/// Deflates the eigenvalues nearest to `targets` (one per real target, one per complex pair
/// given by its member with `im > 0`), one after the other: the eigenvector of the trailing
/// block (the real and imaginary parts for a pair) is rotated onto the leading coordinates by
/// a Householder QR, and what that leaves below the block (round-off) is set to zero.
///
/// # Errors
/// [`KoopmanError::Numerical`] when an eigen-decomposition fails or what the deflation drops
/// below a block is not round-off (`> 1e-8 ||A||`).
pub fn partial_schur(a: MatRef<'_, f64>, targets: &[c64]) -> Result<PartialSchur, KoopmanError> {
    let n = a.nrows();
    let mut t = a.to_owned();
    let mut q = Mat::<f64>::identity(n, n);
    let mut blocks = Vec::with_capacity(targets.len());
    let scale = a.norm_max().max(f64::MIN_POSITIVE);
    let mut j = 0;
    for target in targets {
        if j >= n {
            break;
        }
        let rest = n - j;
        let trailing = t.submatrix(j, j, rest, rest).to_owned();
        let eigen = trailing.eigen().map_err(|_| KoopmanError::Numerical {
            what: "eigen-decomposition in the partial Schur form of A",
        })?;
        let values = eigen.S();
        let vectors = eigen.U();
        let index = (0..rest)
            .filter(|&i| values[i].im >= 0.0)
            .min_by(|&x, &y| {
                let dx = (values[x] - target).norm();
                let dy = (values[y] - target).norm();
                dx.total_cmp(&dy)
            })
            .ok_or(KoopmanError::Numerical {
                what: "eigenvalue of the partial Schur form",
            })?;
        let value = values[index];
        let size = if value.im == 0.0 || rest < 2 { 1 } else { 2 };
        let vector = vectors.col(index);
        // The phase that makes the largest component real, so that a real eigenvector is real.
        let largest = (0..rest)
            .max_by(|&x, &y| vector[x].norm().total_cmp(&vector[y].norm()))
            .unwrap_or(0);
        let phase = vector[largest].conj() * (1.0 / vector[largest].norm().max(f64::MIN_POSITIVE));
        let basis = Mat::from_fn(rest, size, |i, c| {
            let z = vector[i] * phase;
            if c == 0 { z.re } else { z.im }
        });
        let householder = basis.qr().compute_Q();
        let rows = householder.transpose() * t.subrows(j, rest);
        t.as_mut().subrows_mut(j, rest).copy_from(&rows);
        let columns = t.subcols(j, rest) * &householder;
        t.as_mut().subcols_mut(j, rest).copy_from(&columns);
        let basis_columns = q.subcols(j, rest) * &householder;
        q.as_mut().subcols_mut(j, rest).copy_from(&basis_columns);
        let below = t.submatrix(j + size, j, rest - size, size).norm_max();
        if below > 1e-8 * scale {
            return Err(KoopmanError::Numerical {
                what: "partial Schur form of A (an eigenvector did not deflate)",
            });
        }
        t.as_mut()
            .submatrix_mut(j + size, j, rest - size, size)
            .fill(0.0);
        blocks.push((j, size));
        j += size;
    }
    Ok(PartialSchur { q, t, blocks })
}

/// Eigenvalues of a `2 x 2` block `[[a, b], [c, d]]`.
fn block_eigenvalues(a: f64, b: f64, c: f64, d: f64) -> (c64, c64) {
    let mean = 0.5 * (a + d);
    let discriminant = 0.25 * (a - d) * (a - d) + b * c;
    if discriminant >= 0.0 {
        let root = discriminant.sqrt();
        (c64::new(mean + root, 0.0), c64::new(mean - root, 0.0))
    } else {
        let root = (-discriminant).sqrt();
        (c64::new(mean, root), c64::new(mean, -root))
    }
}

/// The Schur form with its leading `moved` blocks (the unstable eigenvalues) put on modulus
/// `1 - shift` (a `1 x 1` block to `+-(1 - shift)`, a `2 x 2` block scaled, so the argument is
/// kept) and the next `partners` blocks set to `1 - shift` with the couplings above the
/// diagonal kept (a `2 x 2` partner block becomes `[[1 - shift, b], [0, 1 - shift]]`), back in
/// the original coordinates: `Q T' Q'`.
fn stabilised(schur: &PartialSchur, moved: usize, partners: usize, shift: f64) -> Mat<f64> {
    &schur.q * stabilised_t(schur, moved, partners, shift) * schur.q.transpose()
}

/// The `T'` of [`stabilised`], in the Schur basis.
fn stabilised_t(schur: &PartialSchur, moved: usize, partners: usize, shift: f64) -> Mat<f64> {
    let mut t = schur.t.clone();
    let target = 1.0 - shift;
    for (number, &(start, size)) in schur.blocks.iter().enumerate().take(moved + partners) {
        let unstable = number < moved;
        if size == 1 {
            let value = t[(start, start)];
            t[(start, start)] = if unstable && value < 0.0 {
                -target
            } else {
                target
            };
        } else if unstable {
            let (a, b, c, d) = (
                t[(start, start)],
                t[(start, start + 1)],
                t[(start + 1, start)],
                t[(start + 1, start + 1)],
            );
            let modulus = block_eigenvalues(a, b, c, d).0.norm();
            let factor = target / modulus;
            for (i, k) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                t[(start + i, start + k)] *= factor;
            }
        } else {
            t[(start, start)] = target;
            t[(start + 1, start + 1)] = target;
            t[(start + 1, start)] = 0.0;
        }
    }
    t
}

/// Counts eigenvalues (a complex pair counts 2) of the leading blocks.
fn eigenvalue_count(schur: &PartialSchur, blocks: usize) -> usize {
    schur
        .blocks
        .iter()
        .take(blocks)
        .map(|&(_, size)| size)
        .sum()
}

/// `A` made Schur-stable: its eigenvalues of modulus above 1 put on modulus `1 - shift`, and
/// `partners` further blocks (the stable eigenvalues nearest to 1, a complex pair as one)
/// set to `1 - shift`, in a partial real Schur form; the smallest of [`STABILITY_SHIFTS`]
/// that computes with `rho <= 1 - shift / 2`. Returns the matrix, the shift, and the numbers
/// of unstable and partner eigenvalues moved. A stable `A` (`rho <= 1`) with no partners is
/// returned rebuilt from its Schur form (equal to round-off), with shift 0.
///
/// # Errors
/// [`KoopmanError::Numerical`] for a failed eigen-decomposition or when no shift computes as
/// stable.
pub fn stable_projection(
    a: MatRef<'_, f64>,
    partners: usize,
) -> Result<(Mat<f64>, f64, usize, usize), KoopmanError> {
    let (schur, unstable_blocks, partner_blocks) = schur_for_projection(a, partners)?;
    project_schur(&schur, unstable_blocks, partner_blocks.min(partners))
}

/// The partial Schur form of `A` with its unstable eigenvalues first, then up to
/// `max_partners` of the others, nearest to 1 first; and the numbers of those blocks.
fn schur_for_projection(
    a: MatRef<'_, f64>,
    max_partners: usize,
) -> Result<(PartialSchur, usize, usize), KoopmanError> {
    if a.nrows() == 0 {
        return Ok((
            PartialSchur {
                q: Mat::zeros(0, 0),
                t: Mat::zeros(0, 0),
                blocks: Vec::new(),
            },
            0,
            0,
        ));
    }
    let values = a.eigenvalues().map_err(|_| KoopmanError::Numerical {
        what: "eigenvalues of A",
    })?;
    let mut unstable: Vec<c64> = values
        .iter()
        .copied()
        .filter(|z| z.im >= 0.0 && z.norm() > 1.0)
        .collect();
    unstable.sort_by(|x, y| y.norm().total_cmp(&x.norm()));
    let mut others: Vec<c64> = values
        .iter()
        .copied()
        .filter(|z| z.im >= 0.0 && z.norm() <= 1.0)
        .collect();
    let one = c64::new(1.0, 0.0);
    others.sort_by(|x, y| (x - one).norm().total_cmp(&(y - one).norm()));
    others.truncate(max_partners);
    let (moved, partners) = (unstable.len(), others.len());
    unstable.extend(others);
    let schur = partial_schur(a, &unstable)?;
    let moved_blocks = moved.min(schur.blocks.len());
    Ok((
        schur.clone(),
        moved_blocks,
        partners.min(schur.blocks.len() - moved_blocks),
    ))
}

/// [`stabilised`] over [`STABILITY_SHIFTS`], the first that computes as stable.
fn project_schur(
    schur: &PartialSchur,
    moved: usize,
    partners: usize,
) -> Result<(Mat<f64>, f64, usize, usize), KoopmanError> {
    let counts = (
        eigenvalue_count(schur, moved),
        eigenvalue_count(schur, moved + partners) - eigenvalue_count(schur, moved),
    );
    if moved + partners == 0 {
        let a = &schur.q * &schur.t * schur.q.transpose();
        return Ok((a, 0.0, 0, 0));
    }
    for shift in STABILITY_SHIFTS {
        let a = stabilised(schur, moved, partners, shift);
        if spectral_radius(a.as_ref())? <= 1.0 - 0.5 * shift {
            return Ok((a, shift, counts.0, counts.1));
        }
    }
    Err(KoopmanError::Numerical {
        what: "stability projection (no shift computes with rho(A) <= 1)",
    })
}

/// The stability-constrained regression: `A` of `unconstrained` (its first `n` rows of
/// coefficients, transposed) made Schur-stable by [`stable_projection`] for each number of
/// partners `0..=MAX_PARTNERS`, the input terms refitted with that `A` fixed
/// ([`Gram::refit_free_rows`]), and the one with the smallest one-step residual kept. A stable
/// `A` keeps its least-squares fit (the report says so).
///
/// # Errors
/// As [`stable_projection`], and a failed refit.
pub(crate) fn constrain_regression(
    unconstrained: Regression,
    gram: &Gram,
    n: usize,
    ridge: f64,
) -> Result<(Regression, StabilityReport), KoopmanError> {
    let a = state_matrix(&unconstrained.coefficients, n);
    let radius_before = spectral_radius(a.as_ref())?;
    if radius_before <= 1.0 {
        let report = StabilityReport::unchanged(radius_before, unconstrained.residual);
        return Ok((unconstrained, report));
    }
    let (schur, moved, partner_blocks) = schur_for_projection(a.as_ref(), MAX_PARTNERS)?;
    let mut best: Option<(f64, Mat<f64>, f64, usize, usize)> = None;
    let mut first_error = None;
    for partners in 0..=partner_blocks {
        // A long chain set to one value may not compute as stable at any shift: that count of
        // partners is skipped (the unstable eigenvalues alone, `partners = 0`, never chain).
        let (stable, shift, unstable_moved, partner_count) =
            match project_schur(&schur, moved, partners) {
                Ok(projection) => projection,
                Err(error) => {
                    first_error.get_or_insert(error);
                    continue;
                }
            };
        let coefficients = gram.refit_free_rows(stable.as_ref(), ridge)?;
        let residual = gram.relative_residual(coefficients.as_ref());
        if best.as_ref().is_none_or(|b| residual < b.0) {
            best = Some((residual, coefficients, shift, unstable_moved, partner_count));
        }
    }
    let Some((residual, coefficients, shift, unstable_moved, partners)) = best else {
        return Err(first_error.unwrap_or(KoopmanError::Numerical {
            what: "stability projection",
        }));
    };
    let moved = StabilityReport {
        unstable_moved,
        partners,
        shift,
        ..StabilityReport::unchanged(radius_before, unconstrained.residual)
    };
    replace_fit(unconstrained, coefficients, residual, n, moved)
}

/// Margin of the constrained least squares: the gain constraints ask `u' A v <= 1 - margin`,
/// and constraint generation stops, and the refinement settles, at a computed
/// `rho(A) <= 1 - margin / 2`, so the round-off of the stored matrix's eigenvalues stays
/// inside the disc. Over a 20-step horizon it scales a mode by `0.99998`.
pub const CONSTRAINED_LS_MARGIN: f64 = 1e-6;

/// Most gain constraints constraint generation adds before it gives up (each is one top
/// singular pair of the current `A`; the lifted dimension is a few tens).
pub const MAX_GAIN_CONSTRAINTS: usize = 400;

/// Bisection steps of the refinement along a segment (the step along it is `2^-steps`).
const REFINEMENT_STEPS: usize = 40;

/// A linear constraint `left' A right <= bound` on the `A` of a fit (`left`, `right` of length
/// `n`). With `left`, `right` the top singular pair of `A` it bounds the gain along that pair,
/// which is how constraint generation (Boots, Siddiqi and Gordon, NIPS 2007) approaches
/// `sigma_max(A) <= 1` one cut at a time.
#[derive(Debug, Clone, PartialEq)]
pub struct GainConstraint {
    /// The left vector `u`.
    pub left: Vec<f64>,
    /// The right vector `v`.
    pub right: Vec<f64>,
    /// The bound on `u' A v`.
    pub bound: f64,
}

/// The least squares over the whole of `K = [A'; B'; N_i']` (`p x n`) subject to gain
/// constraints on its first `n` rows, `A = K[0..n]'`:
/// `min tr(K' H K) - 2 tr(V' K)` s.t. `u_i' A v_i <= d_i`, with `H` (`p x p`, positive
/// definite: `G + N lambda I`) and `V` (`p x n`). Solved through its dual, which has one
/// variable per constraint: with `w_i = H^-1 [v_i; 0]`, the optimum is
/// `K = K0 - sum_i mu_i w_i u_i'` (`K0 = H^-1 V`), where `mu >= 0` minimises
/// `mu' M mu / 2 - mu' (g - d)` with `M_ij = ([v_i; 0]' w_j) (u_i' u_j)` and
/// `g_i = u_i' A0 v_i` (a QP of `r` variables solved by clarabel). Returns `K` and `mu`.
///
/// # Errors
/// [`KoopmanError::Numerical`] when `H` is not positive definite or the dual QP fails, and
/// for inconsistent shapes too (the callers build the shapes).
pub fn gain_constrained_least_squares(
    h: MatRef<'_, f64>,
    v: MatRef<'_, f64>,
    constraints: &[GainConstraint],
) -> Result<(Mat<f64>, Vec<f64>), KoopmanError> {
    use faer::linalg::solvers::Solve;
    let p = h.nrows();
    let n = v.ncols();
    if h.ncols() != p || v.nrows() != p || n > p {
        return Err(KoopmanError::Numerical {
            what: "shapes of the constrained least squares",
        });
    }
    if constraints
        .iter()
        .any(|c| c.left.len() != n || c.right.len() != n || !c.bound.is_finite())
    {
        return Err(KoopmanError::Numerical {
            what: "gain constraint of the wrong length or with a non-finite bound",
        });
    }
    let llt = h.llt(Side::Lower).map_err(|_| KoopmanError::Numerical {
        what: "cholesky of the constrained least squares' quadratic form",
    })?;
    let mut k = llt.solve(v);
    let r = constraints.len();
    if r == 0 {
        return Ok((k, Vec::new()));
    }
    let extended = Mat::from_fn(
        p,
        r,
        |i, j| {
            if i < n { constraints[j].right[i] } else { 0.0 }
        },
    );
    let w = llt.solve(&extended);
    let vw = extended.transpose() * &w;
    let lefts = Mat::from_fn(n, r, |i, j| constraints[j].left[i]);
    let uu = lefts.transpose() * &lefts;
    // g_i - d_i: how far the unconstrained optimum violates each constraint.
    let kv = k.subrows(0, n).transpose() * extended.subrows(0, n);
    let violation: Vec<f64> = (0..r)
        .map(|i| {
            let gain: f64 = (0..n).map(|a| lefts[(a, i)] * kv[(a, i)]).sum();
            gain - constraints[i].bound
        })
        .collect();
    let multipliers = solve_dual(
        r,
        |i, j| 0.5 * (vw[(i, j)] * uu[(i, j)] + vw[(j, i)] * uu[(j, i)]),
        &violation,
    )?;
    for (i, &mu) in multipliers.iter().enumerate() {
        if mu == 0.0 {
            continue;
        }
        for a in 0..n {
            let scale = mu * lefts[(a, i)];
            for row in 0..p {
                k[(row, a)] -= scale * w[(row, i)];
            }
        }
    }
    Ok((k, multipliers))
}

/// `min mu' M mu / 2 - mu' c` over `mu >= 0` by clarabel (`M` PSD, `r x r`, from `entry`).
fn solve_dual(
    r: usize,
    entry: impl Fn(usize, usize) -> f64,
    c: &[f64],
) -> Result<Vec<f64>, KoopmanError> {
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{
        DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
    };
    // Scaled so that the diagonal of M is about one: clarabel's tolerances are absolute.
    let scale = (0..r).map(|i| entry(i, i)).fold(0.0f64, f64::max);
    if !(scale.is_finite() && scale > 0.0) {
        return Err(KoopmanError::Numerical {
            what: "dual of the constrained least squares (zero or non-finite curvature)",
        });
    }
    let (mut rows, mut cols, mut values) = (Vec::new(), Vec::new(), Vec::new());
    for j in 0..r {
        for i in 0..=j {
            rows.push(i);
            cols.push(j);
            values.push(entry(i, j) / scale);
        }
    }
    let p = CscMatrix::new_from_triplets(r, r, rows, cols, values);
    let q: Vec<f64> = c.iter().map(|x| -x / scale).collect();
    let a = CscMatrix::new_from_triplets(r, r, (0..r).collect(), (0..r).collect(), vec![-1.0; r]);
    let b = vec![0.0; r];
    let cones = [SupportedConeT::NonnegativeConeT(r)];
    let settings = DefaultSettings {
        verbose: false,
        max_iter: 200,
        tol_gap_abs: 1e-10,
        tol_gap_rel: 1e-10,
        tol_feas: 1e-10,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings).map_err(|_| {
        KoopmanError::Numerical {
            what: "setup of the dual of the constrained least squares",
        }
    })?;
    solver.solve();
    // Near-duplicate cuts make `M` nearly singular and the interior point may stop short of
    // its tolerances; its iterate is still a feasible `mu`, and the caller checks the
    // stability of what it gives, so only a failure without a finite iterate is an error.
    let finite = solver.solution.x.iter().all(|x| x.is_finite());
    match solver.solution.status {
        SolverStatus::Solved
        | SolverStatus::AlmostSolved
        | SolverStatus::MaxIterations
        | SolverStatus::InsufficientProgress
            if finite =>
        {
            Ok(solver.solution.x.iter().map(|x| x.max(0.0)).collect())
        }
        _ => Err(KoopmanError::Numerical {
            what: "dual of the constrained least squares (clarabel did not solve it)",
        }),
    }
}

/// The top singular pair `(u, sigma, v)` of `A` (`A v = sigma u`).
fn top_singular_pair(a: MatRef<'_, f64>) -> Result<(Vec<f64>, f64, Vec<f64>), KoopmanError> {
    let svd = a
        .svd()
        .map_err(|_| KoopmanError::Numerical { what: "svd of A" })?;
    let values = svd.S().column_vector();
    let top = (0..values.nrows())
        .max_by(|&x, &y| values[x].total_cmp(&values[y]))
        .ok_or(KoopmanError::Numerical {
            what: "svd of an empty A",
        })?;
    let u = svd.U().col(top).iter().copied().collect();
    let v = svd.V().col(top).iter().copied().collect();
    Ok((u, values[top], v))
}

/// The stability-constrained least squares by constraint generation: from the least-squares
/// `K0`, while the computed `rho(A) > 1 - margin / 2`, the top singular pair `(u, v)` of the
/// current `A` adds the constraint `u' A v <= 1 - margin` and the whole `[A B N]` is refitted
/// under all constraints so far ([`gain_constrained_least_squares`]). Each cut is a
/// supporting half-space of the convex set `sigma_max(A) <= 1 - margin`, inside the stable
/// set, so the iterates' objective only grows and the loop stops at the first stable one,
/// long before `sigma_max` is reached. Then the refinement: along the segments from `K0` and
/// from the last unstable iterate to that stable one, the point nearest the unstable end that
/// still computes with `rho <= 1 - margin / 2` (bisection), and the best of the three by
/// objective is kept. Returns `K` and the number of constraints.
///
/// # Errors
/// As [`gain_constrained_least_squares`], and [`KoopmanError::Numerical`] when
/// [`MAX_GAIN_CONSTRAINTS`] cuts do not make `A` stable.
pub fn constraint_generation(
    h: MatRef<'_, f64>,
    v: MatRef<'_, f64>,
    margin: f64,
) -> Result<(Mat<f64>, usize), KoopmanError> {
    let n = v.ncols();
    let stable = |k: &Mat<f64>| -> Result<bool, KoopmanError> {
        let a = state_matrix(k, n);
        Ok(spectral_radius(a.as_ref())? <= 1.0 - 0.5 * margin)
    };
    let (k0, _) = gain_constrained_least_squares(h, v, &[])?;
    if stable(&k0)? {
        return Ok((k0, 0));
    }
    let mut constraints = Vec::new();
    let mut last_unstable = k0.clone();
    let mut current = k0.clone();
    while !stable(&current)? {
        if constraints.len() >= MAX_GAIN_CONSTRAINTS {
            return Err(KoopmanError::Numerical {
                what: "constraint generation (no stable A within the constraint budget)",
            });
        }
        last_unstable = current.clone();
        let a = state_matrix(&current, n);
        let (left, _, right) = top_singular_pair(a.as_ref())?;
        constraints.push(GainConstraint {
            left,
            right,
            bound: 1.0 - margin,
        });
        current = gain_constrained_least_squares(h, v, &constraints)?.0;
    }
    let objective = |k: &Mat<f64>| quadratic_objective(h, v, k, n);
    let mut best = (objective(&current), current.clone());
    for start in [&k0, &last_unstable] {
        let refined = refine_along_segment(start, &current, &stable)?;
        let value = objective(&refined);
        if value < best.0 {
            best = (value, refined);
        }
    }
    Ok((best.1, constraints.len()))
}

/// The point `start + t (end - start)` with the smallest `t` in `[0, 1]` found by bisection
/// that is `stable` (`end` is; `start` is not), so the returned point is stable.
fn refine_along_segment(
    start: &Mat<f64>,
    end: &Mat<f64>,
    stable: &impl Fn(&Mat<f64>) -> Result<bool, KoopmanError>,
) -> Result<Mat<f64>, KoopmanError> {
    let at = |t: f64| start + (end - start) * faer::Scale(t);
    let (mut low, mut high) = (0.0, 1.0);
    let mut best = end.clone();
    for _ in 0..REFINEMENT_STEPS {
        let middle = 0.5 * (low + high);
        let candidate = at(middle);
        if stable(&candidate)? {
            high = middle;
            best = candidate;
        } else {
            low = middle;
        }
    }
    Ok(best)
}

/// Most linearised steps [`constrained_optimum`] takes past the first stable iterate.
pub const MAX_LINEARISED_STEPS: usize = 200;

/// Eigenvalues of modulus above `1 - LINEARISED_BAND` are linearised at each step: the ones
/// the step can push out of the disc (one further inside that crosses is caught by the
/// stability check of the line search and is in the band at the next step).
const LINEARISED_BAND: f64 = 0.05;

/// The continuation stops when a step lowers the objective's excess over the unconstrained
/// optimum by less than this fraction of it.
const LINEARISED_TOLERANCE: f64 = 1e-6;

/// Halvings of the line search of a linearised step before the continuation stops.
const LINE_SEARCH_HALVINGS: usize = 30;

/// Iterations of the Newton start of [`constrained_optimum`] from the unconstrained optimum.
const NEWTON_STEPS: usize = 12;

/// A linear constraint `<C, A> = sum_ab C_ab A_ab <= bound` on the `A` of a fit (`C` is
/// `n x n`): a gain constraint is `C = u v'`, a linearised eigenvalue modulus has rank 2.
#[derive(Debug, Clone)]
struct LinearConstraint {
    matrix: Mat<f64>,
    bound: f64,
}

/// The least squares of [`gain_constrained_least_squares`] under general linear
/// constraints, by the same dual: with `E_i = [C_i'; 0]` (`p x n`) and `W_i = H^-1 E_i`,
/// `K = K0 - sum_i mu_i W_i`, `mu >= 0` minimising `mu' M mu / 2 - mu' (g - d)` with
/// `M_ij = <E_i, W_j>` and `g_i = <E_i, K0>`.
fn linearly_constrained_least_squares(
    llt: &faer::linalg::solvers::Llt<f64>,
    k0: &Mat<f64>,
    constraints: &[LinearConstraint],
) -> Result<Mat<f64>, KoopmanError> {
    use faer::linalg::solvers::Solve;
    let (p, n) = (k0.nrows(), k0.ncols());
    if constraints.is_empty() {
        return Ok(k0.clone());
    }
    let extended: Vec<Mat<f64>> = constraints
        .iter()
        .map(|c| Mat::from_fn(p, n, |i, j| if i < n { c.matrix[(j, i)] } else { 0.0 }))
        .collect();
    let solved: Vec<Mat<f64>> = extended.iter().map(|e| llt.solve(e)).collect();
    let inner = |x: &Mat<f64>, y: &Mat<f64>| -> f64 {
        let mut total = 0.0;
        for j in 0..n {
            for i in 0..n {
                total += x[(i, j)] * y[(i, j)];
            }
        }
        total
    };
    let violation: Vec<f64> = extended
        .iter()
        .zip(constraints)
        .map(|(e, c)| inner(e, k0) - c.bound)
        .collect();
    let r = constraints.len();
    let curvature = Mat::from_fn(r, r, |i, j| inner(&extended[i], &solved[j]));
    let multipliers = solve_dual(
        r,
        |i, j| 0.5 * (curvature[(i, j)] + curvature[(j, i)]),
        &violation,
    )?;
    let mut k = k0.clone();
    for (mu, w) in multipliers.iter().zip(&solved) {
        if *mu != 0.0 {
            k -= w * faer::Scale(*mu);
        }
    }
    Ok(k)
}

/// The gradient `C` of `|lambda|` for the eigenvalue `value` (number `index`) of `A`:
/// `d|lambda| = <C, dA>` with `C_ij = Re(conj(lambda) / |lambda| z_i x_j)`, `x` the right
/// eigenvector and `z'` the matching row of the inverse of the eigenvector matrix `U`
/// (`lu` factors `U'`).
fn modulus_gradient(
    lu: &faer::linalg::solvers::PartialPivLu<c64>,
    vectors: MatRef<'_, c64>,
    index: usize,
    value: c64,
) -> Mat<f64> {
    use faer::linalg::solvers::Solve;
    let n = vectors.nrows();
    let unit = Mat::from_fn(n, 1, |i, _| {
        if i == index {
            c64::new(1.0, 0.0)
        } else {
            c64::new(0.0, 0.0)
        }
    });
    let row = lu.solve(&unit);
    let phase = value.conj() * (1.0 / value.norm());
    let right = vectors.col(index);
    Mat::from_fn(n, n, |i, j| (phase * row[(i, 0)] * right[j]).re)
}

/// The first-order constraints on the eigenvalues of `A` of modulus above
/// `1 - LINEARISED_BAND`: `|lambda(A)| ~ |lambda_c| + Re(conj(lambda_c) / |lambda_c| z' (A -
/// A_c) x) <= 1 - margin` at the current `A_c`, with `x` the right eigenvector and `z'` the
/// matching row of the inverse of the eigenvector matrix (`z' x = 1`); one per complex pair,
/// each scaled to a unit `C` (the dual QP's tolerances are absolute).
fn linearised_radius_constraints(
    a: MatRef<'_, f64>,
    margin: f64,
) -> Result<Vec<LinearConstraint>, KoopmanError> {
    let n = a.nrows();
    let eigen = linearisation_eigen(a)?;
    let values = eigen.S();
    let vectors = eigen.U();
    let lu = vectors.transpose().to_owned().partial_piv_lu();
    let mut constraints = Vec::new();
    for index in 0..n {
        let value = values[index];
        let modulus = value.norm();
        if value.im < 0.0 || modulus <= 1.0 - LINEARISED_BAND || modulus == 0.0 {
            continue;
        }
        let matrix = modulus_gradient(&lu, vectors, index, value);
        constraints.extend(scaled_constraint(matrix, modulus, 1.0 - margin, a));
    }
    Ok(constraints)
}

/// The eigen-decomposition of the current `A` the linearised constraints are taken at.
fn linearisation_eigen(
    a: MatRef<'_, f64>,
) -> Result<faer::linalg::solvers::Eigen<f64>, KoopmanError> {
    a.eigen().map_err(|_| KoopmanError::Numerical {
        what: "eigen-decomposition of A in the linearised continuation",
    })
}

/// The linearised constraint `g(A_c) + <C, A - A_c> <= bound` of a function `g` with value
/// `value_at_current` and gradient `C = matrix` at the current `A_c = a`, as `<C, A> <= d`
/// scaled to a unit `C` (the dual QP's tolerances are absolute); `None` for a zero or
/// non-finite gradient.
fn scaled_constraint(
    matrix: Mat<f64>,
    value_at_current: f64,
    bound: f64,
    a: MatRef<'_, f64>,
) -> Option<LinearConstraint> {
    let n = a.nrows();
    let size = matrix.norm_l2();
    if !(size.is_finite() && size > 0.0) {
        return None;
    }
    let at_current: f64 = (0..n)
        .flat_map(|j| (0..n).map(move |i| (i, j)))
        .map(|(i, j)| matrix[(i, j)] * a[(i, j)])
        .sum();
    Some(LinearConstraint {
        bound: (bound - value_at_current + at_current) / size,
        matrix: matrix * faer::Scale(1.0 / size),
    })
}

/// Two real eigenvalues of `A` in the band closer than this are linearised together, as one
/// cluster of two (see [`linearised_cluster_constraints`]).
const PAIR_DISTANCE: f64 = 0.02;

/// The first-order constraints on the eigenvalues of `A` of modulus above
/// `1 - LINEARISED_BAND`, with two eigenvalues that may meet (a complex pair, or two real ones
/// within [`PAIR_DISTANCE`]) constrained through the trace `t` and determinant `d` of `A`
/// restricted to their invariant subspace: both are inside the circle of radius
/// `r = 1 - margin` if and only if (Jury) `d <= r^2` and `|t| <= r + d / r`, a triangle in
/// `(t, d)`, and `t`, `d` are smooth in `A` where two eigenvalues meet (where `|lambda|` is
/// not). The subspace is the null space of `p(A) = A^2 - t A + d I` (right singular vectors
/// `X` of its two smallest singular values, left ones `W`), so with `Y' = (W' X)^-1 W'`
/// (`Y' X = I`) the restricted matrix is `M = Y' A X`, and to first order
/// `dt = <Y X', dA>`, `dd = <Y adj(M)' X', dA>`. A lone real eigenvalue keeps the constraint
/// of [`linearised_radius_constraints`]. Each constraint is scaled to a unit `C`.
fn linearised_cluster_constraints(
    a: MatRef<'_, f64>,
    margin: f64,
) -> Result<Vec<LinearConstraint>, KoopmanError> {
    let n = a.nrows();
    let eigen = linearisation_eigen(a)?;
    let values = eigen.S();
    let vectors = eigen.U();
    let mut pairs: Vec<(f64, f64)> = Vec::new();
    let mut reals: Vec<(usize, f64)> = Vec::new();
    for index in 0..n {
        let value = values[index];
        if value.norm() <= 1.0 - LINEARISED_BAND {
            continue;
        }
        if value.im > 0.0 {
            pairs.push((2.0 * value.re, value.norm_sqr()));
        } else if value.im == 0.0 {
            reals.push((index, value.re));
        }
    }
    reals.sort_by(|x, y| y.1.total_cmp(&x.1));
    let mut singles = Vec::new();
    let mut position = 0;
    while position < reals.len() {
        let (index, value) = reals[position];
        match reals.get(position + 1) {
            Some(&(_, next)) if value - next < PAIR_DISTANCE => {
                pairs.push((value + next, value * next));
                position += 2;
            }
            _ => {
                singles.push(index);
                position += 1;
            }
        }
    }
    let mut constraints = Vec::new();
    let mut push = |matrix: Mat<f64>, value_at_current: f64, bound: f64| {
        constraints.extend(scaled_constraint(matrix, value_at_current, bound, a));
    };
    if !singles.is_empty() {
        let lu = vectors.transpose().to_owned().partial_piv_lu();
        for index in singles {
            let value = values[index];
            let matrix = modulus_gradient(&lu, vectors, index, value);
            push(matrix, value.norm(), 1.0 - margin);
        }
    }
    let radius = 1.0 - margin;
    for (trace, determinant) in pairs {
        let Some(cluster) = cluster_trace_and_determinant(a, trace, determinant)? else {
            continue;
        };
        push(
            cluster.c_determinant.clone(),
            cluster.determinant,
            radius * radius,
        );
        push(
            &cluster.c_trace - &cluster.c_determinant * faer::Scale(1.0 / radius),
            cluster.trace - cluster.determinant / radius,
            radius,
        );
        push(
            &cluster.c_trace * faer::Scale(-1.0)
                - &cluster.c_determinant * faer::Scale(1.0 / radius),
            -cluster.trace - cluster.determinant / radius,
            radius,
        );
    }
    Ok(constraints)
}

/// The trace and determinant of `A` on the invariant subspace of a cluster of two
/// eigenvalues, and their gradients (`dt = <c_trace, dA>`, `dd = <c_determinant, dA>`).
struct ClusterLinearisation {
    trace: f64,
    determinant: f64,
    c_trace: Mat<f64>,
    c_determinant: Mat<f64>,
}

/// [`ClusterLinearisation`] of the two eigenvalues whose sum and product are about `trace`
/// and `determinant`: `X`, `W` the right and left singular vectors of the two smallest
/// singular values of `p(A) = A^2 - trace A + determinant I` (the cluster's right and left
/// invariant subspaces), `Y = W (W' X)^-T` so that `Y' X = I`, `M = Y' A X`; to first order
/// the cluster's block changes by `Y' dA X`, so `dt = tr(Y' dA X)` (`c_trace = Y X'`) and
/// `dd = tr(adj(M) Y' dA X)` (`c_determinant = Y adj(M)' X'`). `None` when `W' X` is
/// singular (the subspaces are not complementary).
fn cluster_trace_and_determinant(
    a: MatRef<'_, f64>,
    trace: f64,
    determinant: f64,
) -> Result<Option<ClusterLinearisation>, KoopmanError> {
    let n = a.nrows();
    let polynomial = Mat::from_fn(n, n, |i, j| {
        let mut total = if i == j { determinant } else { 0.0 };
        for k in 0..n {
            total += a[(i, k)] * a[(k, j)];
        }
        total - trace * a[(i, j)]
    });
    let svd = polynomial.svd().map_err(|_| KoopmanError::Numerical {
        what: "svd of the cluster polynomial of A",
    })?;
    let singular = svd.S().column_vector();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&x, &y| singular[x].total_cmp(&singular[y]));
    let x = Mat::from_fn(n, 2, |i, c| svd.V()[(i, order[c])]);
    let w = Mat::from_fn(n, 2, |i, c| svd.U()[(i, order[c])]);
    let wx = w.transpose() * &x;
    let det_wx = wx[(0, 0)] * wx[(1, 1)] - wx[(0, 1)] * wx[(1, 0)];
    if !(det_wx.is_finite() && det_wx.abs() > 1e-12) {
        return Ok(None);
    }
    let inverse_transposed = Mat::from_fn(2, 2, |i, j| {
        [[wx[(1, 1)], -wx[(1, 0)]], [-wx[(0, 1)], wx[(0, 0)]]][i][j] / det_wx
    });
    let y = &w * &inverse_transposed;
    let m = y.transpose() * a * &x;
    let adjugate_transposed = Mat::from_fn(2, 2, |i, j| {
        [[m[(1, 1)], -m[(1, 0)]], [-m[(0, 1)], m[(0, 0)]]][i][j]
    });
    Ok(Some(ClusterLinearisation {
        trace: m[(0, 0)] + m[(1, 1)],
        determinant: m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)],
        c_trace: &y * x.transpose(),
        c_determinant: &y * &adjugate_transposed * x.transpose(),
    }))
}

/// The constrained least squares continued past the first stable iterate towards a local
/// optimum over the stable set: from the result of [`constraint_generation`] (stable), each
/// step linearises the moduli of the eigenvalues near the unit circle at the current `A`
/// (exact to first order where the gain cuts are only supporting half-spaces of the much
/// smaller set `sigma_max(A) <= 1`), solves the least squares under those linear
/// constraints, and moves towards it by the longest of `1, 1/2, 1/4, ...` of the way that
/// lowers the objective and still computes with `rho(A) <= 1 - margin / 2`. So every iterate
/// is stable, the objective only falls, and the result is never worse than constraint
/// generation's. It stops when a step gains less than `LINEARISED_TOLERANCE` of the excess
/// over the unconstrained optimum, when no fraction of a step is accepted, or after
/// [`MAX_LINEARISED_STEPS`]. Returns `K`, the gain constraints and the accepted steps.
///
/// # Errors
/// As [`constraint_generation`], and [`KoopmanError::Numerical`] when an eigen-decomposition
/// fails.
pub fn constrained_optimum(
    h: MatRef<'_, f64>,
    v: MatRef<'_, f64>,
    margin: f64,
) -> Result<(Mat<f64>, usize, usize), KoopmanError> {
    continued_optimum(h, v, margin, &[&[Linearisation::Moduli]])
}

/// [`constrained_optimum`] with a second linearisation: from the same start (constraint
/// generation's result or the Newton start), one descent under the linearised moduli
/// (as [`constrained_optimum`]) continued by one under the clusters' trace and determinant
/// (two eigenvalues that may meet, by Jury's conditions on their block), and one the other way
/// round; the end with the smaller objective is kept. Each descent stops at a point where its
/// own linearisation finds no better stable step, which the other may still find (where two
/// eigenvalues meet the moduli are not smooth; a lone eigenvalue is linearised the same way by
/// both). The first descent is [`constrained_optimum`]'s, so the result is never worse than
/// it by the objective. Returns `K`, the gain constraints and the accepted steps of the kept
/// pair of descents.
///
/// # Errors
/// As [`constrained_optimum`].
pub fn constrained_optimum_clusters(
    h: MatRef<'_, f64>,
    v: MatRef<'_, f64>,
    margin: f64,
) -> Result<(Mat<f64>, usize, usize), KoopmanError> {
    continued_optimum(
        h,
        v,
        margin,
        &[
            &[Linearisation::Moduli, Linearisation::Clusters],
            &[Linearisation::Clusters, Linearisation::Moduli],
        ],
    )
}

/// Constraint generation, the Newton start, then for each of `orders` its descents one after
/// the other from that start; the end with the smallest objective (the first of equals) is
/// kept. Returns `K`, the gain constraints and the accepted steps of the kept order.
fn continued_optimum(
    h: MatRef<'_, f64>,
    v: MatRef<'_, f64>,
    margin: f64,
    orders: &[&[Linearisation]],
) -> Result<(Mat<f64>, usize, usize), KoopmanError> {
    let (first_stable, constraints) = constraint_generation(h, v, margin)?;
    if constraints == 0 {
        return Ok((first_stable, 0, 0));
    }
    let problem = LinearisedProblem::new(h, v, margin)?;
    let start = problem.newton_start(first_stable)?;
    let mut best: Option<(f64, Mat<f64>, usize)> = None;
    for order in orders {
        let mut end = start.clone();
        let mut steps = 0;
        for &linearisation in *order {
            let (next, taken) = problem.descend(end, linearisation)?;
            end = next;
            steps += taken;
        }
        let value = problem.objective(&end);
        if best.as_ref().is_none_or(|b| value < b.0) {
            best = Some((value, end, steps));
        }
    }
    let (_, k, steps) = best.ok_or(KoopmanError::Numerical {
        what: "descents of the constrained optimum",
    })?;
    Ok((k, constraints, steps))
}

/// How the eigenvalues of `A` near the unit circle are linearised by a descent step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Linearisation {
    /// Each modulus on its own ([`linearised_radius_constraints`]).
    Moduli,
    /// Two eigenvalues that may meet by their trace and determinant
    /// ([`linearised_cluster_constraints`]).
    Clusters,
}

impl Linearisation {
    fn constraints(
        self,
        a: MatRef<'_, f64>,
        margin: f64,
    ) -> Result<Vec<LinearConstraint>, KoopmanError> {
        match self {
            Self::Moduli => linearised_radius_constraints(a, margin),
            Self::Clusters => linearised_cluster_constraints(a, margin),
        }
    }
}

/// The quadratic form of a constrained least squares with its factor and unconstrained
/// optimum `K0`, shared by the Newton start and the descents.
struct LinearisedProblem<'a> {
    h: MatRef<'a, f64>,
    v: MatRef<'a, f64>,
    margin: f64,
    llt: faer::linalg::solvers::Llt<f64>,
    k0: Mat<f64>,
    optimum: f64,
}

impl<'a> LinearisedProblem<'a> {
    fn new(h: MatRef<'a, f64>, v: MatRef<'a, f64>, margin: f64) -> Result<Self, KoopmanError> {
        use faer::linalg::solvers::Solve;
        let llt = h.llt(Side::Lower).map_err(|_| KoopmanError::Numerical {
            what: "cholesky of the constrained least squares' quadratic form",
        })?;
        let k0 = llt.solve(v);
        let optimum = quadratic_objective(h, v, &k0, v.ncols());
        Ok(Self {
            h,
            v,
            margin,
            llt,
            k0,
            optimum,
        })
    }

    fn objective(&self, k: &Mat<f64>) -> f64 {
        quadratic_objective(self.h, self.v, k, self.v.ncols())
    }

    fn stable(&self, k: &Mat<f64>) -> Result<bool, KoopmanError> {
        let n = self.v.ncols();
        let a = state_matrix(k, n);
        Ok(spectral_radius(a.as_ref())? <= 1.0 - 0.5 * self.margin)
    }

    /// The better of `first_stable` and the stable iterates of Newton's iteration on the
    /// linearised moduli from the unconstrained optimum: each iterate is the least squares
    /// under the constraints linearised at the one before, so it converges (quadratically,
    /// for simple eigenvalues) to the boundary point nearest `K0`, which the gain cuts may
    /// have left for another, more costly one. Its iterates need not be stable.
    fn newton_start(&self, first_stable: Mat<f64>) -> Result<Mat<f64>, KoopmanError> {
        let n = self.v.ncols();
        let mut value = self.objective(&first_stable);
        let mut current = first_stable;
        let mut newton = self.k0.clone();
        for _ in 0..NEWTON_STEPS {
            let a = state_matrix(&newton, n);
            let linearised = linearised_radius_constraints(a.as_ref(), self.margin)?;
            newton = linearly_constrained_least_squares(&self.llt, &self.k0, &linearised)?;
            let newton_value = self.objective(&newton);
            if newton_value < value && self.stable(&newton)? {
                value = newton_value;
                current = newton.clone();
            }
        }
        Ok(current)
    }

    /// Descent steps from the stable `start`: each solves the least squares under the
    /// constraints linearised at the current point and moves towards it by the longest of
    /// `1, 1/2, 1/4, ...` of the way that lowers the objective and still computes with
    /// `rho(A) <= 1 - margin / 2`; stops when a step gains less than `LINEARISED_TOLERANCE`
    /// of the excess over the unconstrained optimum, when no fraction is accepted, or after
    /// [`MAX_LINEARISED_STEPS`]. Returns the end and the accepted steps.
    fn descend(
        &self,
        start: Mat<f64>,
        linearisation: Linearisation,
    ) -> Result<(Mat<f64>, usize), KoopmanError> {
        let n = self.v.ncols();
        let mut value = self.objective(&start);
        let mut current = start;
        let mut steps = 0;
        while steps < MAX_LINEARISED_STEPS {
            let a = state_matrix(&current, n);
            let linearised = linearisation.constraints(a.as_ref(), self.margin)?;
            let target = linearly_constrained_least_squares(&self.llt, &self.k0, &linearised)?;
            let direction = &target - &current;
            let mut fraction = 1.0;
            let mut accepted = None;
            for _ in 0..LINE_SEARCH_HALVINGS {
                let candidate = &current + &direction * faer::Scale(fraction);
                let candidate_value = self.objective(&candidate);
                if candidate_value < value && self.stable(&candidate)? {
                    accepted = Some((candidate, candidate_value));
                    break;
                }
                fraction *= 0.5;
            }
            let Some((candidate, candidate_value)) = accepted else {
                break;
            };
            let gain = value - candidate_value;
            let excess = value - self.optimum;
            current = candidate;
            value = candidate_value;
            steps += 1;
            if gain <= LINEARISED_TOLERANCE * excess {
                break;
            }
        }
        Ok((current, steps))
    }
}

/// Which solver of the constrained least squares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ConstrainedSolver {
    /// [`constraint_generation`]: the first stable iterate, refined along two segments.
    FirstStable,
    /// [`constrained_optimum`]: continued to a local optimum over the stable set.
    Optimum,
    /// [`constrained_optimum_clusters`]: the same with the clusters' linearisation too.
    OptimumClusters,
}

impl ConstrainedSolver {
    /// `K`, the gain constraints and the linearised steps of the problem `(h, v)`.
    fn solve(
        self,
        h: MatRef<'_, f64>,
        v: MatRef<'_, f64>,
        margin: f64,
    ) -> Result<(Mat<f64>, usize, usize), KoopmanError> {
        match self {
            Self::FirstStable => {
                constraint_generation(h, v, margin).map(|(k, constraints)| (k, constraints, 0))
            }
            Self::Optimum => constrained_optimum(h, v, margin),
            Self::OptimumClusters => constrained_optimum_clusters(h, v, margin),
        }
    }
}

/// Which rows of `K` the constrained least squares refits with `A`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum InputTerms {
    /// `[A B N_i]` together (`Stability::ConstrainedLeastSquares`).
    Refitted,
    /// `A` alone, `B` and the `N_i` kept from the least squares
    /// (`Stability::ConstrainedLeastSquaresKeepInputs`).
    Kept,
}

/// The constrained least squares over `A` alone with the input rows `K0[n..p]` of the
/// least-squares `K0` held fixed: the same problem as [`constraint_generation`] on the
/// quadratic form restricted to the first `n` rows, `H_zz` and `V_z - H_zu K0_u`. Returns the
/// whole `K` (the kept input rows below the constrained `A'`) and the number of constraints.
///
/// # Errors
/// As [`constraint_generation`]; [`KoopmanError::Numerical`] for `n` above the rows of `K0`.
pub fn constrained_state_matrix(
    h: MatRef<'_, f64>,
    v: MatRef<'_, f64>,
    k0: MatRef<'_, f64>,
    margin: f64,
) -> Result<(Mat<f64>, usize), KoopmanError> {
    let n = v.ncols();
    let p = h.nrows();
    if n > p || k0.nrows() != p || k0.ncols() != n || h.ncols() != p || v.nrows() != p {
        return Err(KoopmanError::Numerical {
            what: "shapes of the constrained least squares over A alone",
        });
    }
    state_matrix_by(h, v, k0, margin, ConstrainedSolver::FirstStable)
        .map(|(k, constraints, _)| (k, constraints))
}

/// [`constrained_state_matrix`] by either solver (shapes checked by the caller).
fn state_matrix_by(
    h: MatRef<'_, f64>,
    v: MatRef<'_, f64>,
    k0: MatRef<'_, f64>,
    margin: f64,
    solver: ConstrainedSolver,
) -> Result<(Mat<f64>, usize, usize), KoopmanError> {
    let n = v.ncols();
    let free = h.nrows() - n;
    let h_zz = h.submatrix(0, 0, n, n).to_owned();
    let v_z = v.subrows(0, n) - h.submatrix(0, n, n, free) * k0.subrows(n, free);
    let (a_rows, constraints, steps) = solver.solve(h_zz.as_ref(), v_z.as_ref(), margin)?;
    let mut k = k0.to_owned();
    k.as_mut().subrows_mut(0, n).copy_from(&a_rows);
    Ok((k, constraints, steps))
}

/// The stability-constrained regression by constraint generation ([`constraint_generation`]
/// on the fit's quadratic form, the ridge included; with [`InputTerms::Kept`] over `A` alone,
/// [`constrained_state_matrix`]). A stable least-squares `A` is kept.
///
/// # Errors
/// As [`constraint_generation`].
pub(crate) fn constrained_least_squares_regression(
    unconstrained: Regression,
    gram: &Gram,
    n: usize,
    ridge: f64,
    input_terms: InputTerms,
    solver: ConstrainedSolver,
) -> Result<(Regression, StabilityReport), KoopmanError> {
    let a = state_matrix(&unconstrained.coefficients, n);
    let radius_before = spectral_radius(a.as_ref())?;
    let unstable_moved = a
        .eigenvalues()
        .map_err(|_| KoopmanError::Numerical {
            what: "eigenvalues of A",
        })?
        .iter()
        .filter(|z: &&c64| z.norm() > 1.0)
        .count();
    if radius_before <= 1.0 {
        let report = StabilityReport::unchanged(radius_before, unconstrained.residual);
        return Ok((unconstrained, report));
    }
    let mut h = gram.g.clone();
    for i in 0..h.nrows() {
        h[(i, i)] += gram.samples as f64 * ridge;
    }
    let (coefficients, constraints, linearised_steps) = match input_terms {
        InputTerms::Refitted => solver.solve(h.as_ref(), gram.v.as_ref(), CONSTRAINED_LS_MARGIN)?,
        InputTerms::Kept => state_matrix_by(
            h.as_ref(),
            gram.v.as_ref(),
            unconstrained.coefficients.as_ref(),
            CONSTRAINED_LS_MARGIN,
            solver,
        )?,
    };
    let residual = gram.relative_residual(coefficients.as_ref());
    let moved = StabilityReport {
        unstable_moved,
        shift: CONSTRAINED_LS_MARGIN,
        constraints,
        linearised_steps,
        ..StabilityReport::unchanged(radius_before, unconstrained.residual)
    };
    replace_fit(unconstrained, coefficients, residual, n, moved)
}

/// The constrained fit in place of `unconstrained`: its `coefficients` and one-step
/// `residual`, and the report `moved` (what the method changed, over the unchanged fit's
/// report) with the residual after and the radius after, computed on the stored `A`.
///
/// # Errors
/// As [`spectral_radius`].
fn replace_fit(
    unconstrained: Regression,
    coefficients: Mat<f64>,
    residual: f64,
    n: usize,
    moved: StabilityReport,
) -> Result<(Regression, StabilityReport), KoopmanError> {
    let report = StabilityReport {
        radius_after: spectral_radius(state_matrix(&coefficients, n).as_ref())?,
        residual_after: residual,
        ..moved
    };
    Ok((
        Regression {
            coefficients,
            residual,
            ..unconstrained
        },
        report,
    ))
}

/// `tr(K' H K) - 2 tr(K' V)` over the first `n` columns of `K`: the least-squares objective
/// of the constrained fits, up to its constant.
fn quadratic_objective(h: MatRef<'_, f64>, v: MatRef<'_, f64>, k: &Mat<f64>, n: usize) -> f64 {
    let hk = h * k;
    let mut total = 0.0;
    for j in 0..n {
        for i in 0..k.nrows() {
            total += k[(i, j)] * (hk[(i, j)] - 2.0 * v[(i, j)]);
        }
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_linearised_modulus_of_a_complex_pair_matches_the_change_of_its_eigenvalues() {
        // A non-normal 3 x 3 with one complex pair of modulus sqrt(1.04) (the third eigenvalue,
        // 0.5, is outside the band): one constraint. Its first-order change of |lambda| under
        // a small perturbation E is compared with the moduli that faer's eigenvalues give for
        // A and A + E; the difference is second order in E.
        let a = Mat::from_fn(3, 3, |i, j| {
            [[1.0, -0.2, 0.7], [0.2, 1.0, -0.4], [0.0, 0.0, 0.5]][i][j]
        });
        let perturbation = Mat::from_fn(3, 3, |i, j| 1e-6 * ((3 * i + j) as f64 - 3.7).sin());
        let (first, second) = (
            linearised_radius_constraints(a.as_ref(), 0.0).expect("constraints"),
            linearised_radius_constraints(a.as_ref(), 1e-3).expect("constraints"),
        );
        assert_eq!((first.len(), second.len()), (1, 1));
        // The constraint is stored scaled to a unit C: its scale from the two margins' bounds.
        let size = 1e-3 / (first[0].bound - second[0].bound);
        let inner: f64 = (0..3)
            .flat_map(|i| (0..3).map(move |j| (i, j)))
            .map(|(i, j)| first[0].matrix[(i, j)] * perturbation[(i, j)])
            .sum();
        let predicted = size * inner;
        let modulus = |m: &Mat<f64>| spectral_radius(m.as_ref()).expect("eigenvalues");
        let actual = modulus(&(&a + &perturbation)) - modulus(&a);
        assert!((modulus(&a) - 1.04f64.sqrt()).abs() < 1e-12);
        assert!(predicted.abs() > 1e-7, "{predicted}");
        assert!(
            (actual - predicted).abs() < 1e-3 * predicted.abs(),
            "{actual} {predicted}"
        );
    }

    /// The sum and product of the two eigenvalues of `a` nearest to `centre`.
    fn nearest_pair(a: &Mat<f64>, centre: f64) -> (f64, f64) {
        let mut values: Vec<c64> = a.eigenvalues().expect("eigenvalues");
        values.sort_by(|x, y| (x - centre).norm().total_cmp(&(y - centre).norm()));
        let (sum, product) = (values[0] + values[1], values[0] * values[1]);
        assert!(sum.im.abs() < 1e-12 && product.im.abs() < 1e-12);
        (sum.re, product.re)
    }

    #[test]
    fn the_cluster_trace_and_determinant_are_first_order_exact_where_two_eigenvalues_meet() {
        // A defective double eigenvalue 1.01 (a Jordan block in skewed coordinates) and 0.5,
        // where |lambda| is not differentiable: under E (~1e-5) the pair splits by about
        // sqrt(1e-5), but its sum and product move smoothly. Their first-order change, from
        // the gradients, is compared with faer's eigenvalues of A + E; the error is second
        // order in E. A complex pair (modulus sqrt(1.04)) is checked the same way.
        let jordan = Mat::from_fn(3, 3, |i, j| {
            [[1.01, 1.0, 0.3], [0.0, 1.01, -0.2], [0.0, 0.0, 0.5]][i][j]
        });
        let skew = Mat::from_fn(3, 3, |i, j| {
            [[1.0, 0.4, 0.0], [0.0, 1.0, 0.7], [0.2, 0.0, 1.0]][i][j]
        });
        let inverse = {
            use faer::linalg::solvers::DenseSolveCore;
            skew.partial_piv_lu().inverse()
        };
        let defective = &skew * &jordan * &inverse;
        let complex = Mat::from_fn(3, 3, |i, j| {
            [[1.0, -0.2, 0.7], [0.2, 1.0, -0.4], [0.0, 0.0, 0.5]][i][j]
        });
        let perturbation = Mat::from_fn(3, 3, |i, j| 1e-5 * ((3 * i + j) as f64 - 3.7).sin());
        for (a, centre, trace, determinant) in
            [(&defective, 1.01, 2.02, 1.0201), (&complex, 1.0, 2.0, 1.04)]
        {
            let cluster = cluster_trace_and_determinant(a.as_ref(), trace, determinant)
                .expect("svd")
                .expect("complementary subspaces");
            assert!((cluster.trace - trace).abs() < 1e-9, "{}", cluster.trace);
            assert!(
                (cluster.determinant - determinant).abs() < 1e-9,
                "{}",
                cluster.determinant
            );
            let inner = |c: &Mat<f64>| -> f64 {
                (0..3)
                    .flat_map(|i| (0..3).map(move |j| (i, j)))
                    .map(|(i, j)| c[(i, j)] * perturbation[(i, j)])
                    .sum()
            };
            let (sum, product) = nearest_pair(&(a + &perturbation), centre);
            let (sum0, product0) = nearest_pair(a, centre);
            for (actual, predicted) in [
                (sum - sum0, inner(&cluster.c_trace)),
                (product - product0, inner(&cluster.c_determinant)),
            ] {
                assert!(predicted.abs() > 1e-7, "{predicted}");
                assert!(
                    (actual - predicted).abs() < 1e-3 * predicted.abs(),
                    "{actual} {predicted}"
                );
            }
        }
        // The defective pair gives the three Jury constraints (d <= r^2, +-t <= r + d / r),
        // the first violated by exactly d - r^2 (here 1.0201 - r^2) in the unit scaling.
        let margin = 1e-3;
        let constraints = linearised_cluster_constraints(defective.as_ref(), margin).expect("lin");
        assert_eq!(constraints.len(), 3);
        let value = |c: &LinearConstraint| -> f64 {
            (0..3)
                .flat_map(|i| (0..3).map(move |j| (i, j)))
                .map(|(i, j)| c.matrix[(i, j)] * defective[(i, j)])
                .sum::<f64>()
                - c.bound
        };
        let cluster = cluster_trace_and_determinant(defective.as_ref(), 2.02, 1.0201)
            .expect("svd")
            .expect("cluster");
        let size = cluster.c_determinant.norm_l2();
        let r = 1.0 - margin;
        assert!(
            (value(&constraints[0]) * size - (1.0201 - r * r)).abs() < 1e-9,
            "{}",
            value(&constraints[0]) * size
        );
        // t - d / r <= r reads (r - l1)(r - l2) / r >= 0: here (r - 1.01)^2 / r, satisfied.
        assert!(value(&constraints[1]) < 0.0 && value(&constraints[2]) < 0.0);
    }
}
