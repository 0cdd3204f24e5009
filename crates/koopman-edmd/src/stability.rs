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
use crate::regression::{Regression, spectral_radius};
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
    /// The shift used (one of [`STABILITY_SHIFTS`]; 0 when `A` was stable as fitted).
    pub shift: f64,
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
    fn relative_residual(&self, k: MatRef<'_, f64>) -> f64 {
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
    let a = unconstrained
        .coefficients
        .subrows(0, n)
        .transpose()
        .to_owned();
    let radius_before = spectral_radius(a.as_ref())?;
    if radius_before <= 1.0 {
        let report = StabilityReport {
            radius_before,
            radius_after: radius_before,
            residual_before: unconstrained.residual,
            residual_after: unconstrained.residual,
            unstable_moved: 0,
            partners: 0,
            shift: 0.0,
        };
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
    let stored_a = coefficients.subrows(0, n).transpose().to_owned();
    let report = StabilityReport {
        radius_before,
        radius_after: spectral_radius(stored_a.as_ref())?,
        residual_before: unconstrained.residual,
        residual_after: residual,
        unstable_moved,
        partners,
        shift,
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
