//! The covariance of a Kalman filter's estimate's deviation from the model's open-loop
//! prediction started from an earlier estimate (a plan solved from it): what an
//! event trigger that compares the estimate with the plan must normalise by.
//! [`DeviationSource`] says which noise the deviation is made of; `DeviationTracker` holds the
//! recursion with its buffers (allocated once, nothing allocated per step).

use crate::linalg::{SparseColumns, Square};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};

/// Which noise moves the estimate away from the model's open-loop prediction in
/// [`crate::LiftedKalmanFilter::start_deviation`]. Between the solve at `k_j` and step
/// `k_j + i` the estimate moves by `x+ = A_a x + B_a u' + K nu` and the prediction by
/// `A_a x + B_a u'`, so the deviation `d_i` obeys `d_{i+1} = A_a d_i + K nu_{i+1}`, `d_0 = 0`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviationSource {
    /// The whole innovation, white with covariance `S` when the model is exact with process
    /// noise `Q`, `Q_d` and measurement noise `R`:
    /// `Sigma_{i+1} = A_a Sigma_i A_a' + K S K'`. A chi-square test on it is calibrated for
    /// that hypothesis; the model's residual counts as noise.
    #[default]
    Innovation,
    /// The measurement noise alone: the true system follows the plan exactly (no process
    /// noise, no model error) and only the sensor is noisy, so a deviation the model's
    /// residual causes is one a re-solve should correct. Then, with `e` the estimation error
    /// and `e- = A_a e`, `e+ = (I - K C_a) e- + K v`, the deviation is
    /// `d_i = e(k_j + i) - A_a^i e(k_j)` and its covariance `D` follows with the error
    /// covariance `P_e` (the filter's recursion with `Q = 0` and the filter's own gains,
    /// from `P_e = 0` at a (re)start: the error the sensor noise alone causes, not the
    /// starting uncertainty of coordinates the outputs barely observe, which would never
    /// decay) and the cross covariance `Y = Cov(d, e)`:
    ///
    /// ```text
    /// predict:  P_e- = A P_e A',  Y- = A Y A',  D- = A D A'
    /// update:   D+  = D- - K C Y-' - Y- C' K' + K (C P_e- C' + R) K'
    ///           Y+  = (Y- - K C P_e-)(I - K C)' + K R K'
    ///           P_e+ = (I - K C) P_e- (I - K C)' + K R K'
    /// ```
    ///
    /// (`A = A_a(u')`, `C = C_a`, `D_0 = Y_0 = 0` at the solve).
    Measurement,
}

/// The recursion of [`DeviationSource`] on the filter's estimated coordinates, computed into
/// work buffers by a step and kept by [`DeviationTracker::commit`] (so that a failed step
/// leaves it as it was).
#[derive(Debug, Clone)]
pub(crate) struct DeviationTracker {
    source: DeviationSource,
    tracking: bool,
    /// `D` (the deviation's covariance), `Y`, `P_e`.
    deviation: Square,
    cross: Square,
    error: Square,
    deviation_work: Square,
    cross_work: Square,
    error_work: Square,
    /// Which work buffers the last step filled.
    filled: bool,
    scratch: Square,
    /// `p x n_r`: `C P_e-`, `C Y-'`.
    c_error: Mat<f64>,
    c_cross: Mat<f64>,
    /// `n_r x p`: `K G`, `K R`, `M C'`.
    gain_g: Mat<f64>,
    gain_r: Mat<f64>,
    times_c: Mat<f64>,
    /// `p x p`: `C P_e- C' + R`.
    g: Mat<f64>,
}

impl DeviationTracker {
    /// A tracker for `n_r` estimated coordinates and `p` outputs, not tracking, `P_e = 0`.
    pub(crate) fn new(n_r: usize, p: usize) -> Self {
        Self {
            source: DeviationSource::Innovation,
            tracking: false,
            deviation: Square::zeros(n_r),
            cross: Square::zeros(n_r),
            error: Square::zeros(n_r),
            deviation_work: Square::zeros(n_r),
            cross_work: Square::zeros(n_r),
            error_work: Square::zeros(n_r),
            filled: false,
            scratch: Square::zeros(n_r),
            c_error: Mat::zeros(p, n_r),
            c_cross: Mat::zeros(p, n_r),
            gain_g: Mat::zeros(n_r, p),
            gain_r: Mat::zeros(n_r, p),
            times_c: Mat::zeros(n_r, p),
            g: Mat::zeros(p, p),
        }
    }

    /// The source, with `P_e` restarted at zero and the tracking stopped.
    pub(crate) fn set_source(&mut self, source: DeviationSource) {
        self.source = source;
        self.restart();
    }

    pub(crate) fn source(&self) -> DeviationSource {
        self.source
    }

    /// A new run: not tracking, `P_e = 0`.
    pub(crate) fn restart(&mut self) {
        self.error.fill(0.0);
        self.tracking = false;
    }

    /// `D = Y = 0`, tracking from now on.
    pub(crate) fn start(&mut self) {
        self.deviation.fill(0.0);
        self.cross.fill(0.0);
        self.tracking = true;
    }

    pub(crate) fn deviation(&self) -> Option<&Square> {
        self.tracking.then_some(&self.deviation)
    }

    fn measures(&self) -> bool {
        self.source == DeviationSource::Measurement
    }

    /// `X <- A X A'` for every tracked matrix, into the work buffers.
    pub(crate) fn predict(&mut self, a: &Square) {
        self.filled = false;
        if self.measures() {
            congruence(a, &self.error, &mut self.scratch, &mut self.error_work);
            self.error_work.symmetrise();
        }
        if self.tracking {
            congruence(
                a,
                &self.deviation,
                &mut self.scratch,
                &mut self.deviation_work,
            );
            self.deviation_work.symmetrise();
            if self.measures() {
                congruence(a, &self.cross, &mut self.scratch, &mut self.cross_work);
            }
        }
        self.filled = true;
    }

    /// The measurement update with the filter's gain `K` (`n_r x p`), `K S` (`gain_s`), `C_a`
    /// on the estimated coordinates and the `R` of this update, into the work buffers.
    pub(crate) fn update(
        &mut self,
        gain: &Mat<f64>,
        gain_s: &Mat<f64>,
        c: &Mat<f64>,
        r: &Mat<f64>,
    ) {
        self.filled = false;
        match self.source {
            DeviationSource::Innovation => {
                if self.tracking {
                    self.deviation_work.copy_from(&self.deviation);
                    product(self.deviation_work.as_mut(), gain_s, gain.transpose(), 1.0);
                    self.deviation_work.symmetrise();
                }
            }
            DeviationSource::Measurement => self.update_measurement(gain, c, r),
        }
        self.filled = true;
    }

    fn update_measurement(&mut self, gain: &Mat<f64>, c: &Mat<f64>, r: &Mat<f64>) {
        // C P_e-, G = C P_e- C' + R, K R.
        set_product(self.c_error.as_mut(), c, self.error.as_ref());
        self.g.copy_from(r);
        product(self.g.as_mut(), &self.c_error, c.transpose(), 1.0);
        set_product(self.gain_r.as_mut(), gain, r.as_ref());
        if self.tracking {
            // D+ = D- - K W - (K W)' + K G K',  W = C Y-'.
            set_product(self.c_cross.as_mut(), c, self.cross.as_ref().transpose());
            set_product(self.scratch.as_mut(), gain, self.c_cross.as_ref());
            self.deviation_work.copy_from(&self.deviation);
            let mut deviation_work = self.deviation_work.as_mut();
            deviation_work -= self.scratch.as_ref();
            deviation_work -= self.scratch.as_ref().transpose();
            set_product(self.gain_g.as_mut(), gain, self.g.as_ref());
            product(
                self.deviation_work.as_mut(),
                &self.gain_g,
                gain.transpose(),
                1.0,
            );
            self.deviation_work.symmetrise();
            // Y+ = M - (M C') K' + K R K',  M = Y- - K C P_e-.
            let factors = SensorUpdate {
                gain,
                c,
                c_error: &self.c_error,
                gain_r: &self.gain_r,
            };
            factors.apply(&self.cross, &mut self.cross_work, &mut self.times_c);
        }
        // P_e+ = N - (N C') K' + K R K',  N = P_e- - K C P_e-.
        let factors = SensorUpdate {
            gain,
            c,
            c_error: &self.c_error,
            gain_r: &self.gain_r,
        };
        factors.apply(&self.error, &mut self.error_work, &mut self.times_c);
        self.error_work.symmetrise();
    }

    /// `X <- T X T'` for every tracked matrix (`T` on the estimated coordinates, by its
    /// non-zero entries).
    pub(crate) fn transform(&mut self, t: &SparseColumns) {
        self.filled = false;
        if self.measures() {
            t.congruence(&self.error, &mut self.scratch, &mut self.error_work);
            self.error_work.symmetrise();
        }
        if self.tracking {
            t.congruence(&self.deviation, &mut self.scratch, &mut self.deviation_work);
            self.deviation_work.symmetrise();
            if self.measures() {
                t.congruence(&self.cross, &mut self.scratch, &mut self.cross_work);
            }
        }
        self.filled = true;
    }

    /// Whether the work buffers of the last step are finite.
    pub(crate) fn work_is_finite(&self) -> bool {
        (!self.measures() || self.error_work.is_all_finite())
            && (!self.tracking
                || (self.deviation_work.is_all_finite()
                    && (!self.measures() || self.cross_work.is_all_finite())))
    }

    /// Keeps the last step's work buffers.
    pub(crate) fn commit(&mut self) {
        if !self.filled {
            return;
        }
        if self.measures() {
            std::mem::swap(&mut self.error, &mut self.error_work);
        }
        if self.tracking {
            std::mem::swap(&mut self.deviation, &mut self.deviation_work);
            if self.measures() {
                std::mem::swap(&mut self.cross, &mut self.cross_work);
            }
        }
        self.filled = false;
    }
}

/// `out = a m a'` through `scratch = a m`.
fn congruence(a: &Square, m: &Square, scratch: &mut Square, out: &mut Square) {
    set_product_ref(scratch.as_mut(), a.as_ref(), m.as_ref());
    set_product_ref(out.as_mut(), scratch.as_ref(), a.as_ref().transpose());
}

/// `out = a b`.
/// The factors of a sensor-driven update `X+ = M - (M C') K' + K R K'`, `M = X- - K C P_e-`,
/// which moves both the cross covariance `Y` and the error covariance `P_e`.
struct SensorUpdate<'a> {
    gain: &'a Mat<f64>,
    c: &'a Mat<f64>,
    /// `C P_e-`.
    c_error: &'a Mat<f64>,
    /// `K R`.
    gain_r: &'a Mat<f64>,
}

impl SensorUpdate<'_> {
    /// `out <- X+` from `prior = X-`, with `times_c` (`n_r x p`) as scratch for `M C'`.
    fn apply(&self, prior: &Square, out: &mut Square, times_c: &mut Mat<f64>) {
        out.copy_from(prior);
        product(out.as_mut(), self.gain, self.c_error.as_ref(), -1.0);
        set_product_ref(times_c.as_mut(), out.as_ref(), self.c.transpose());
        product(out.as_mut(), times_c, self.gain.transpose(), -1.0);
        product(out.as_mut(), self.gain_r, self.gain.transpose(), 1.0);
    }
}

fn set_product(out: MatMut<'_, f64>, a: &Mat<f64>, b: MatRef<'_, f64>) {
    set_product_ref(out, a.as_ref(), b);
}

/// `out = a b` on views.
fn set_product_ref(out: MatMut<'_, f64>, a: MatRef<'_, f64>, b: MatRef<'_, f64>) {
    matmul(out, Accum::Replace, a, b, 1.0, Par::Seq);
}

/// `out += alpha a b`.
fn product(out: MatMut<'_, f64>, a: &Mat<f64>, b: MatRef<'_, f64>, alpha: f64) {
    matmul(out, Accum::Add, a.as_ref(), b, alpha, Par::Seq);
}
