//! The fitted lifting `z = psi(window)`: observables evaluated on a window of outputs and
//! model inputs, in the world frame or the frame of a pose, with scaling from training data.

use crate::error::{KoopmanError, check_finite, check_len, invalid};
use crate::spec::{CentreSelection, Frame, ModelSpec, Observable, RbfKernel, Scaling};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tracking_core::CoreError;
use tracking_core::{Command, FrameEntry, FrameMap, InputTransform, Pose, PoseFrame};

/// A lifting fitted to data: the observables (with RBF centres filled in), the scaling, the
/// frame and the input transform. Everything needed to rebuild `psi` elsewhere (the JSON model
/// file carries this struct).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lifting {
    /// Observables in the order of `z`; RBF centres are in scaled argument units.
    pub(crate) observables: Vec<Observable>,
    pub(crate) scaling: Scaling,
    pub(crate) frame: Frame,
    pub(crate) input_transform: InputTransform,
    /// Model sample time, s.
    pub(crate) dt: f64,
    pub(crate) output_dim: usize,
    pub(crate) input_dim: usize,
    /// Per output component: nonlinear arguments are `(y_c - centre_c) / half_range_c`.
    pub(crate) argument_centre: Vec<f64>,
    pub(crate) argument_half_range: Vec<f64>,
    /// Per lifted coordinate: `z_i = raw_i / column_scale_i`.
    pub(crate) column_scale: Vec<f64>,
    pub(crate) history: usize,
    pub(crate) lifted_dim: usize,
}

/// Model input `u'` from a physical input vector.
pub(crate) fn model_input(
    transform: InputTransform,
    input: &[f64],
) -> Result<Vec<f64>, KoopmanError> {
    let mut out = Vec::new();
    model_input_into(transform, input, &mut out)?;
    Ok(out)
}

/// [`model_input`] into `out`, reusing its capacity.
fn model_input_into(
    transform: InputTransform,
    input: &[f64],
    out: &mut Vec<f64>,
) -> Result<(), KoopmanError> {
    out.clear();
    match transform {
        InputTransform::Identity => out.extend_from_slice(input),
        _ => match Command::from_slice(input) {
            Some(command) if input.len() == 2 => out.extend(transform.forward(command)),
            _ => {
                return Err(KoopmanError::Core(CoreError::Dimension {
                    what: "input for the product transform (v, delta)",
                    expected: 2,
                    got: input.len(),
                }));
            }
        },
    }
    Ok(())
}

/// Buffers of [`Lifting::lift_into`]: kept by the caller so that lifting a window at every
/// control step allocates nothing once they have grown to the window's size.
#[derive(Debug, Clone, Default)]
pub struct LiftBuffers {
    /// Commands after the rate limits.
    pub(crate) limited: Vec<Vec<f64>>,
    /// Model inputs of the window.
    pub(crate) model_inputs: Vec<Vec<f64>>,
    /// Outputs in the lifting's frame, flat.
    pub(crate) framed: Vec<f64>,
}

/// Arguments of an RBF or polynomial observable held on the stack while a row is lifted.
const ARGUMENTS_ON_STACK: usize = 8;

fn filter_length(tau: f64, window_factor: f64, dt: f64) -> usize {
    // The tolerance keeps 3 x 0.1 / 0.05 at 6 despite rounding.
    ((window_factor * tau / dt - 1e-9).ceil() as usize).max(1)
}

/// The most recent outputs and inputs of a window, as [`Lifting`] uses them.
type RecentWindow<'w> = (&'w [Vec<f64>], &'w [Vec<f64>]);

/// The frame entries of `delays` delays (or differences, `differences`) of the output
/// `components` starting at lifted index `offset`: positions (or vectors) where both x and y
/// are delayed, angles where the yaw is (delays only); the error names what cannot be moved to
/// another frame (one position component without the other).
fn delayed_pose_entries(
    components: &[usize],
    delays: usize,
    differences: bool,
    offset: usize,
    scale: &dyn Fn(usize) -> f64,
) -> Result<Vec<FrameEntry>, &'static str> {
    let at = |component: usize| {
        components
            .iter()
            .position(|&c| c == component)
            .map(|j| offset + j * delays)
    };
    let mut entries = Vec::new();
    match (at(0), at(1)) {
        (Some(x), Some(y)) => {
            for i in 0..delays {
                let (x, y) = (x + i, y + i);
                let (x_scale, y_scale) = (scale(x), scale(y));
                entries.push(if differences {
                    FrameEntry::Vector {
                        x,
                        y,
                        x_scale,
                        y_scale,
                    }
                } else {
                    FrameEntry::Position {
                        x,
                        y,
                        x_scale,
                        y_scale,
                    }
                });
            }
        }
        (None, None) => {}
        _ => return Err("delays or differences of one position component without the other"),
    }
    if let (Some(yaw), false) = (at(2), differences) {
        for i in 0..delays {
            entries.push(FrameEntry::Angle {
                index: yaw + i,
                scale: scale(yaw + i),
            });
        }
    }
    Ok(entries)
}

impl Lifting {
    /// The coordinates whose next value the lifting itself fixes, each with its exact row of
    /// the scaled regression `z(k+1) = K' [z(k); u'(k) / input_scale]`: the constant (itself)
    /// and the input delays (`d_1(k+1) = u'_c(k)`, `d_i(k+1) = d_(i-1)(k)`), as
    /// `(coordinate, [(regressor column, coefficient)])`.
    pub(crate) fn exact_rows(&self, input_scale: &[f64]) -> Vec<(usize, Vec<(usize, f64)>)> {
        let scale = |i: usize| self.column_scale[i];
        let mut rows = Vec::new();
        let mut offset = 0;
        for observable in &self.observables {
            let (size, _) = observable_size(observable, self.output_dim, self.dt);
            match observable {
                Observable::Constant => rows.push((offset, vec![(offset, 1.0)])),
                Observable::InputDelays { components, delays } => {
                    for (j, &c) in components.iter().enumerate() {
                        let first = offset + j * delays;
                        rows.push((
                            first,
                            vec![(self.lifted_dim + c, input_scale[c] / scale(first))],
                        ));
                        for i in 1..*delays {
                            let (to, from) = (first + i, first + i - 1);
                            rows.push((to, vec![(from, scale(from) / scale(to))]));
                        }
                    }
                }
                _ => {}
            }
            offset += size;
        }
        rows
    }
}

/// Most past samples one observable may look back: far beyond any recording (1000 s at
/// 0.01 s), and small enough that a window's arithmetic cannot overflow.
pub const MAX_HISTORY_STEPS: usize = 100_000;

/// Number of lifted coordinates and past samples of one observable.
fn observable_size(observable: &Observable, output_dim: usize, dt: f64) -> (usize, usize) {
    match observable {
        Observable::Output => (output_dim, 0),
        Observable::Constant => (1, 0),
        Observable::SinCos { components } => (2 * components.len(), 0),
        Observable::Polynomial { degree, components } => {
            (monomials(components.len(), *degree).len(), 0)
        }
        Observable::Rbf { count, centres, .. } => (centres.as_ref().map_or(*count, Vec::len), 0),
        Observable::OutputDelays { components, delays } => (components.len() * delays, *delays),
        Observable::OutputDifferences { components, lags } => (components.len() * lags, *lags),
        Observable::InputDelays { components, delays } => (components.len() * delays, *delays),
        Observable::FilteredInputs {
            components,
            time_constants,
            window_factor,
        } => {
            let history = time_constants
                .iter()
                .map(|tau| filter_length(*tau, *window_factor, dt))
                .max()
                .unwrap_or(1);
            (components.len() * time_constants.len(), history)
        }
        Observable::InputTrig {
            time_constant,
            window_factor,
            ..
        } => (
            2,
            time_constant.map_or(1, |tau| filter_length(tau, *window_factor, dt)),
        ),
    }
}

/// Exponent tuples of all monomials of total degree `2..=degree` in `variables` variables,
/// graded, then lexicographic (first variable's exponent descending).
pub(crate) fn monomials(variables: usize, degree: u32) -> Vec<Vec<u32>> {
    fn rec(remaining: u32, variables: usize, prefix: &mut Vec<u32>, out: &mut Vec<Vec<u32>>) {
        if prefix.len() + 1 == variables {
            prefix.push(remaining);
            out.push(prefix.clone());
            prefix.pop();
            return;
        }
        for e in (0..=remaining).rev() {
            prefix.push(e);
            rec(remaining - e, variables, prefix, out);
            prefix.pop();
        }
    }
    let mut out = Vec::new();
    if variables == 0 {
        return out;
    }
    for total in 2..=degree {
        rec(total, variables, &mut Vec::new(), &mut out);
    }
    out
}

/// The outputs of a window in the lifting's frame, as a flat `(history + 1) x output_dim`
/// buffer, oldest first.
fn framed_outputs(outputs: &[Vec<f64>], origin: Option<Pose>, buffer: &mut Vec<f64>) {
    buffer.clear();
    let frame = origin.map(PoseFrame::new);
    for output in outputs {
        match frame {
            Some(frame) => {
                let pose = frame.to_frame(Pose::new(output[0], output[1], output[2]));
                buffer.extend_from_slice(&pose.to_array());
                buffer.extend_from_slice(&output[3..]);
            }
            None => buffer.extend_from_slice(output),
        }
    }
}

impl Lifting {
    /// Builds the lifting from a spec and the physical dimensions, with identity scaling and
    /// RBF centres as given (the fit replaces them).
    pub(crate) fn unfitted(
        spec: &ModelSpec,
        dt: f64,
        output_dim: usize,
        input_dim: usize,
    ) -> Result<Self, KoopmanError> {
        spec.validate()?;
        if spec.frame == Frame::Pose && output_dim < 3 {
            return Err(invalid(
                "frame",
                format!("\"pose\" needs outputs [x, y, yaw, ..], got {output_dim} components"),
            ));
        }
        let model_input_dim = match spec.input_transform {
            InputTransform::Identity => input_dim,
            _ => {
                if input_dim != 2 {
                    return Err(invalid(
                        "input_transform",
                        format!("needs inputs (v, delta), got {input_dim} components"),
                    ));
                }
                2
            }
        };
        for (index, observable) in spec.observables.iter().enumerate() {
            let check = |field: &str, list: &[usize], bound: usize| match list
                .iter()
                .find(|&&c| c >= bound)
            {
                Some(c) => Err(invalid(
                    format!("observables[{index}].{field}"),
                    format!("component {c} out of range (dimension {bound})"),
                )),
                None => Ok(()),
            };
            match observable {
                Observable::SinCos { components }
                | Observable::Polynomial { components, .. }
                | Observable::Rbf { components, .. }
                | Observable::OutputDelays { components, .. }
                | Observable::OutputDifferences { components, .. } => {
                    check("components", components, output_dim)?;
                }
                Observable::InputDelays { components, .. }
                | Observable::FilteredInputs { components, .. } => {
                    check("components", components, model_input_dim)?;
                }
                Observable::InputTrig { input, angle, .. } => {
                    check("input", &[*input], model_input_dim)?;
                    check("angle", &[*angle], output_dim)?;
                }
                Observable::Output | Observable::Constant => {}
            }
            // A filter's window is its time constant in steps: a huge one (1e20 s) would
            // saturate the window length and overflow the window arithmetic downstream.
            let (_, past) = observable_size(observable, output_dim, dt);
            if past > MAX_HISTORY_STEPS {
                return Err(invalid(
                    format!("observables[{index}]"),
                    format!(
                        "looks back {past} steps of {dt} s, more than {MAX_HISTORY_STEPS}: \
                         shorten its delays, lags or time constants"
                    ),
                ));
            }
        }
        let mut lifting = Self {
            observables: spec.observables.clone(),
            scaling: spec.scaling,
            frame: spec.frame,
            input_transform: spec.input_transform,
            dt,
            output_dim,
            input_dim,
            argument_centre: vec![0.0; output_dim],
            argument_half_range: vec![1.0; output_dim],
            column_scale: Vec::new(),
            history: 0,
            lifted_dim: 0,
        };
        lifting.refresh_sizes();
        Ok(lifting)
    }

    pub(crate) fn refresh_sizes(&mut self) {
        let (mut lifted, mut history) = (0, 0);
        for observable in &self.observables {
            let (size, past) = observable_size(observable, self.output_dim, self.dt);
            lifted += size;
            history = history.max(past);
        }
        self.lifted_dim = lifted;
        self.history = history;
        if self.column_scale.len() != lifted {
            self.column_scale = vec![1.0; lifted];
        }
    }

    /// Lifted dimension `n_lift`.
    pub fn lifted_dim(&self) -> usize {
        self.lifted_dim
    }

    /// Past samples the lifting needs.
    pub fn history(&self) -> usize {
        self.history
    }

    /// Observables (RBF centres in scaled units).
    pub fn observables(&self) -> &[Observable] {
        &self.observables
    }

    /// The frame of the lifting.
    pub fn frame(&self) -> Frame {
        self.frame
    }

    /// The input transform.
    pub fn input_transform(&self) -> InputTransform {
        self.input_transform
    }

    /// Model sample time, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Index in `z` of the first state coordinate, when the lifting contains the state.
    pub fn state_offset(&self) -> Option<usize> {
        let mut offset = 0;
        for observable in &self.observables {
            if *observable == Observable::Output {
                return Some(offset);
            }
            offset += observable_size(observable, self.output_dim, self.dt).0;
        }
        None
    }

    /// How the lifted state moves when its frame moves (see [`FrameMap`]): `Ok(None)` for a
    /// world-frame lifting. In the pose frame, the current pose and past poses (output delays)
    /// are poses: their positions are translated and rotated, their yaws shifted; differences
    /// of positions, `(cos, sin)` of the yaw and the speed along the heading (`input_trig` on
    /// the yaw) are vectors, rotated; inputs, their delays and filters, the constant,
    /// differences of yaws and outputs beyond the pose do not depend on the frame.
    ///
    /// # Errors
    /// [`KoopmanError::InvalidSetting`] naming the observable whose value is not one of these
    /// in the frame (a polynomial or an RBF of the pose, `sin_cos` of a position, delays or
    /// differences of one position component without the other): it has no such map.
    pub fn frame_map(&self) -> Result<Option<FrameMap>, KoopmanError> {
        if self.frame == Frame::World {
            return Ok(None);
        }
        const POSE: [usize; 3] = [0, 1, 2];
        let not_reframable = |index: usize, what: &str| {
            invalid(
                format!("observables[{index}]"),
                format!("{what} cannot be moved to another frame (no state estimate for it)"),
            )
        };
        let scale = |i: usize| self.column_scale[i];
        let mut entries = Vec::new();
        let mut input_only = Vec::new();
        let mut offset = 0;
        for (index, observable) in self.observables.iter().enumerate() {
            let (size, _) = observable_size(observable, self.output_dim, self.dt);
            match observable {
                Observable::Output => {
                    entries.push(FrameEntry::Position {
                        x: offset,
                        y: offset + 1,
                        x_scale: scale(offset),
                        y_scale: scale(offset + 1),
                    });
                    entries.push(FrameEntry::Angle {
                        index: offset + 2,
                        scale: scale(offset + 2),
                    });
                }
                Observable::Constant
                | Observable::InputDelays { .. }
                | Observable::FilteredInputs { .. } => input_only.extend(offset..offset + size),
                Observable::SinCos { components } => {
                    for (j, &c) in components.iter().enumerate() {
                        match c {
                            0 | 1 => return Err(not_reframable(index, "sin_cos of a position")),
                            // Pushed as (sin, cos): (cos, sin) is the heading vector.
                            2 => entries.push(FrameEntry::Heading {
                                cos: offset + 2 * j + 1,
                                sin: offset + 2 * j,
                                cos_scale: scale(offset + 2 * j + 1),
                                sin_scale: scale(offset + 2 * j),
                            }),
                            _ => {}
                        }
                    }
                }
                Observable::Polynomial { components, .. } | Observable::Rbf { components, .. } => {
                    if components.iter().any(|c| POSE.contains(c)) {
                        return Err(not_reframable(
                            index,
                            "a polynomial or RBF of pose components",
                        ));
                    }
                }
                Observable::OutputDelays { components, delays }
                | Observable::OutputDifferences {
                    components,
                    lags: delays,
                } => {
                    let differences = matches!(observable, Observable::OutputDifferences { .. });
                    delayed_pose_entries(components, *delays, differences, offset, &scale)
                        .map(|new| entries.extend(new))
                        .map_err(|what| not_reframable(index, what))?;
                }
                Observable::InputTrig { angle, .. } => match angle {
                    0 | 1 => return Err(not_reframable(index, "input_trig of a position")),
                    // Pushed as (speed cos, speed sin): a vector along the heading.
                    2 => entries.push(FrameEntry::Vector {
                        x: offset,
                        y: offset + 1,
                        x_scale: scale(offset),
                        y_scale: scale(offset + 1),
                    }),
                    _ => {}
                },
            }
            offset += size;
        }
        Ok(Some(
            FrameMap::new(self.lifted_dim, entries)?.with_input_only(input_only)?,
        ))
    }

    /// Per lifted coordinate, the divisor applied to its raw value.
    pub fn column_scale(&self) -> &[f64] {
        &self.column_scale
    }

    /// Model inputs `u'` of a sequence of physical inputs.
    pub(crate) fn model_inputs(&self, inputs: &[Vec<f64>]) -> Result<Vec<Vec<f64>>, KoopmanError> {
        inputs
            .iter()
            .map(|input| {
                self.check_input(input)?;
                model_input(self.input_transform, input)
            })
            .collect()
    }

    /// Checks that a physical input has the input dimension and finite components.
    fn check_input(&self, input: &[f64]) -> Result<(), KoopmanError> {
        check_len("input", self.input_dim, input.len())?;
        check_finite("input", input)?;
        Ok(())
    }

    /// Default frame origin of a window: its current pose in the pose frame.
    pub(crate) fn default_origin(&self, current: &[f64]) -> Option<Pose> {
        match self.frame {
            Frame::World => None,
            Frame::Pose => Some(Pose::new(current[0], current[1], current[2])),
        }
    }

    /// Lifts the last `history + 1` outputs and `history` model inputs of a window (checked
    /// by the caller) in the frame of `origin`.
    pub(crate) fn lift_checked(
        &self,
        outputs: &[Vec<f64>],
        model_inputs: &[Vec<f64>],
        origin: Option<Pose>,
        framed: &mut Vec<f64>,
        z: &mut [f64],
    ) {
        self.lift_raw(outputs, model_inputs, origin, framed, z);
        for (value, scale) in z.iter_mut().zip(&self.column_scale) {
            *value /= scale;
        }
    }

    /// As [`Lifting::lift_checked`] without the column scaling: the raw observables, which
    /// the fit caches and scales once the column scale is known (`raw / scale` is the same
    /// operation `lift_checked` applies, so the rows agree bit for bit).
    pub(crate) fn lift_raw(
        &self,
        outputs: &[Vec<f64>],
        model_inputs: &[Vec<f64>],
        origin: Option<Pose>,
        framed: &mut Vec<f64>,
        z: &mut [f64],
    ) {
        let h = self.history;
        let outputs = &outputs[outputs.len() - 1 - h..];
        let model_inputs = &model_inputs[model_inputs.len() - h..];
        framed_outputs(outputs, origin, framed);
        self.raw_features(framed, model_inputs, z);
    }

    /// The most recent `history + 1` outputs and `history` inputs of a window, after checking
    /// that it has one more output than inputs, enough history, and finite outputs of the
    /// output dimension (the inputs are checked where they are transformed).
    fn checked_window<'w>(
        &self,
        outputs: &'w [Vec<f64>],
        inputs: &'w [Vec<f64>],
    ) -> Result<RecentWindow<'w>, KoopmanError> {
        check_len(
            "window outputs (one more than inputs)",
            inputs.len() + 1,
            outputs.len(),
        )?;
        if inputs.len() < self.history {
            return Err(KoopmanError::WindowTooShort {
                needed: self.history,
                got: inputs.len(),
            });
        }
        let recent_outputs = &outputs[outputs.len() - 1 - self.history..];
        let recent_inputs = &inputs[inputs.len() - self.history..];
        for output in recent_outputs {
            check_len("window output", self.output_dim, output.len())?;
            check_finite("window output", output)?;
        }
        Ok((recent_outputs, recent_inputs))
    }

    /// [`Lifting::lift`] into `z` with the caller's `buffers` (the inputs already through
    /// the model's rate limits): nothing is allocated once `z` and the buffers have grown to
    /// the window's size. Returns the frame origin.
    ///
    /// # Errors
    /// As [`Lifting::lift`].
    pub(crate) fn lift_into(
        &self,
        outputs: &[Vec<f64>],
        inputs: &[Vec<f64>],
        model_inputs: &mut Vec<Vec<f64>>,
        framed: &mut Vec<f64>,
        z: &mut Vec<f64>,
    ) -> Result<Option<Pose>, KoopmanError> {
        let (outputs, inputs) = self.checked_window(outputs, inputs)?;
        model_inputs.resize_with(inputs.len(), Vec::new);
        for (input, out) in inputs.iter().zip(model_inputs.iter_mut()) {
            self.check_input(input)?;
            model_input_into(self.input_transform, input, out)?;
        }
        let current = &outputs[outputs.len() - 1];
        let origin = self.default_origin(current);
        z.clear();
        z.resize(self.lifted_dim, 0.0);
        self.lift_checked(outputs, model_inputs, origin, framed, z);
        Ok(origin)
    }

    /// Lifts a window of physical outputs and inputs (at least `history` past samples; only
    /// the most recent are used) in the frame of `origin` (`None`: the lifting's default, the
    /// current pose in the pose frame, the world otherwise).
    ///
    /// # Errors
    /// [`KoopmanError::WindowTooShort`], [`CoreError::Dimension`](tracking_core::CoreError::Dimension) or
    /// [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite).
    pub fn lift(
        &self,
        outputs: &[Vec<f64>],
        inputs: &[Vec<f64>],
        origin: Option<Pose>,
    ) -> Result<(Vec<f64>, Option<Pose>), KoopmanError> {
        let (outputs, inputs) = self.checked_window(outputs, inputs)?;
        let model_inputs = self.model_inputs(inputs)?;
        let current = &outputs[outputs.len() - 1];
        let origin = origin.or_else(|| self.default_origin(current));
        let mut z = vec![0.0; self.lifted_dim];
        self.lift_checked(outputs, &model_inputs, origin, &mut Vec::new(), &mut z);
        Ok((z, origin))
    }

    /// The scaled arguments of `components`, in `stack` when they fit (no allocation per
    /// lifted row), else in `heap`.
    fn arguments<'a>(
        &self,
        framed_current: &[f64],
        components: &[usize],
        stack: &'a mut [f64; ARGUMENTS_ON_STACK],
        heap: &'a mut Vec<f64>,
    ) -> &'a [f64] {
        let args: &mut [f64] = if components.len() <= ARGUMENTS_ON_STACK {
            &mut stack[..components.len()]
        } else {
            heap.resize(components.len(), 0.0);
            heap
        };
        for (arg, &c) in args.iter_mut().zip(components) {
            *arg = self.argument(framed_current, c);
        }
        args
    }

    fn argument(&self, framed_current: &[f64], component: usize) -> f64 {
        (framed_current[component] - self.argument_centre[component])
            / self.argument_half_range[component]
    }

    fn filtered(&self, model_inputs: &[Vec<f64>], component: usize, tau: f64, factor: f64) -> f64 {
        let h = model_inputs.len();
        let length = filter_length(tau, factor, self.dt).min(h);
        let a = (-self.dt / tau).exp();
        let mut value = model_inputs[h - length][component];
        for input in &model_inputs[h - length + 1..] {
            value = a * value + (1.0 - a) * input[component];
        }
        value
    }

    /// Raw (unscaled) observables; `framed` holds `history + 1` outputs, flat.
    pub(crate) fn raw_features(&self, framed: &[f64], model_inputs: &[Vec<f64>], z: &mut [f64]) {
        let n = self.output_dim;
        let h = self.history;
        let current = &framed[h * n..(h + 1) * n];
        let past = |i: usize, c: usize| framed[(h - i) * n + c];
        let mut index = 0;
        let mut push = |value: f64| {
            z[index] = value;
            index += 1;
        };
        for observable in &self.observables {
            match observable {
                Observable::Output => current.iter().for_each(|&v| push(v)),
                Observable::Constant => push(1.0),
                Observable::SinCos { components } => {
                    for &c in components {
                        let (sin, cos) = current[c].sin_cos();
                        push(sin);
                        push(cos);
                    }
                }
                Observable::Polynomial { degree, components } => {
                    let mut stack = [0.0; ARGUMENTS_ON_STACK];
                    let mut heap = Vec::new();
                    let args = self.arguments(current, components, &mut stack, &mut heap);
                    for exponents in monomials(components.len(), *degree) {
                        push(
                            exponents
                                .iter()
                                .zip(args)
                                .map(|(&e, &a)| a.powi(e as i32))
                                .product(),
                        );
                    }
                }
                Observable::Rbf {
                    kernel,
                    width,
                    components,
                    centres,
                    ..
                } => {
                    let mut stack = [0.0; ARGUMENTS_ON_STACK];
                    let mut heap = Vec::new();
                    let args = self.arguments(current, components, &mut stack, &mut heap);
                    let width2 = width * width;
                    // The kernel is matched once per observable, not per centre, so the
                    // loops hold one distance and one `exp` (or `ln`) per centre.
                    let squared_distance = |centre: &Vec<f64>| {
                        args.iter()
                            .zip(centre)
                            .map(|(a, c)| (a - c) * (a - c))
                            .sum::<f64>()
                            / width2
                    };
                    match kernel {
                        RbfKernel::Gaussian => {
                            for centre in centres.iter().flatten() {
                                push((-squared_distance(centre)).exp());
                            }
                        }
                        RbfKernel::ThinPlate => {
                            for centre in centres.iter().flatten() {
                                let r2 = squared_distance(centre);
                                push(if r2 > 0.0 { 0.5 * r2 * r2.ln() } else { 0.0 });
                            }
                        }
                    }
                }
                Observable::OutputDelays { components, delays } => {
                    for &c in components {
                        (1..=*delays).for_each(|i| push(past(i, c)));
                    }
                }
                Observable::OutputDifferences { components, lags } => {
                    for &c in components {
                        (1..=*lags).for_each(|i| push(current[c] - past(i, c)));
                    }
                }
                Observable::InputDelays { components, delays } => {
                    for &c in components {
                        (1..=*delays).for_each(|i| push(model_inputs[h - i][c]));
                    }
                }
                Observable::FilteredInputs {
                    components,
                    time_constants,
                    window_factor,
                } => {
                    for &c in components {
                        for &tau in time_constants {
                            push(self.filtered(model_inputs, c, tau, *window_factor));
                        }
                    }
                }
                Observable::InputTrig {
                    input,
                    angle,
                    time_constant,
                    window_factor,
                } => {
                    let speed = match time_constant {
                        Some(tau) => self.filtered(model_inputs, *input, *tau, *window_factor),
                        None => model_inputs[h - 1][*input],
                    };
                    let (sin, cos) = current[*angle].sin_cos();
                    push(speed * cos);
                    push(speed * sin);
                }
            }
        }
    }

    /// Sets the argument scaling from framed current outputs (flat, `output_dim` per sample).
    pub(crate) fn fit_argument_scaling(&mut self, currents: &[f64]) {
        if self.scaling == Scaling::None || currents.is_empty() {
            return;
        }
        let n = self.output_dim;
        for c in 0..n {
            let (lo, hi) = currents
                .iter()
                .skip(c)
                .step_by(n)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                    (lo.min(v), hi.max(v))
                });
            let half = 0.5 * (hi - lo);
            self.argument_centre[c] = 0.5 * (hi + lo);
            self.argument_half_range[c] = if half > 1e-9 { half } else { 1.0 };
        }
    }

    /// Chooses RBF centres (where none are given) among the scaled arguments of the framed
    /// current outputs.
    pub(crate) fn fit_centres(&mut self, currents: &[f64]) -> Result<(), KoopmanError> {
        let n = self.output_dim;
        let samples = currents.len() / n.max(1);
        let mut observables = std::mem::take(&mut self.observables);
        for (index, observable) in observables.iter_mut().enumerate() {
            if let Observable::Rbf {
                count,
                components,
                selection,
                seed,
                centres,
                ..
            } = observable
            {
                if centres.is_some() {
                    continue;
                }
                if samples < *count {
                    return Err(invalid(
                        format!("observables[{index}].count"),
                        format!("{count} centres from only {samples} samples"),
                    ));
                }
                let points: Vec<Vec<f64>> = (0..samples)
                    .map(|s| {
                        components
                            .iter()
                            .map(|&c| self.argument(&currents[s * n..(s + 1) * n], c))
                            .collect()
                    })
                    .collect();
                *centres = Some(choose_centres(&points, *count, *selection, *seed));
            }
        }
        self.observables = observables;
        self.refresh_sizes();
        Ok(())
    }

    /// Sets the column scaling from the largest magnitude of each raw coordinate.
    pub(crate) fn fit_column_scale(&mut self, largest_magnitude: &[f64]) {
        self.column_scale = largest_magnitude
            .iter()
            .map(|&m| {
                if self.scaling == Scaling::None || m.is_nan() || m <= 1e-12 {
                    1.0
                } else {
                    m
                }
            })
            .collect();
    }

    /// Checks the fitted lifting's internal consistency (after decoding a file).
    pub(crate) fn check_consistency(&self) -> Result<(), KoopmanError> {
        let bad = |reason: String| Err(KoopmanError::InvalidModel { reason });
        // First: the sizes below are counted in steps of `dt`.
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return bad(format!("sample time {} is not positive", self.dt));
        }
        let mut copy = self.clone();
        copy.column_scale.clear();
        copy.refresh_sizes();
        if copy.lifted_dim != self.lifted_dim || copy.history != self.history {
            return bad(format!(
                "lifting declares {} coordinates and history {}, its observables give {} and {}",
                self.lifted_dim, self.history, copy.lifted_dim, copy.history
            ));
        }
        if self.column_scale.len() != self.lifted_dim
            || self.argument_centre.len() != self.output_dim
            || self.argument_half_range.len() != self.output_dim
        {
            return bad("scaling vectors do not match the lifting".to_owned());
        }
        for (what, scales) in [
            ("column scale", &self.column_scale),
            ("output half-range", &self.argument_half_range),
        ] {
            if let Some((index, scale)) = scales
                .iter()
                .enumerate()
                .find(|(_, s)| !(s.is_finite() && **s > 0.0))
            {
                // An infinite one comes from data whose range overflows (a glitch of 1e308).
                return bad(format!(
                    "scales must be positive and finite: {what} {index} is {scale} (from data \
                     whose values or range are not finite?)"
                ));
            }
        }
        for observable in &self.observables {
            if let Observable::Rbf {
                centres,
                components,
                ..
            } = observable
            {
                match centres {
                    Some(c) if c.iter().all(|c| c.len() == components.len()) => {}
                    _ => return bad("RBF centres missing or of the wrong length".to_owned()),
                }
            }
        }
        Ok(())
    }
}

/// Picks `count` centres among `points`.
fn choose_centres(
    points: &[Vec<f64>],
    count: usize,
    selection: CentreSelection,
    seed: u64,
) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // A subsample keeps k-means cheap on large data sets.
    const SUBSAMPLE: usize = 4000;
    let sample: Vec<&Vec<f64>> = if points.len() > SUBSAMPLE {
        (0..SUBSAMPLE)
            .map(|_| &points[rng.random_range(0..points.len())])
            .collect()
    } else {
        points.iter().collect()
    };
    let distance2 =
        |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();
    match selection {
        CentreSelection::RandomSamples => {
            let mut indices: Vec<usize> = (0..sample.len()).collect();
            for i in 0..count.min(indices.len()) {
                let j = rng.random_range(i..indices.len());
                indices.swap(i, j);
            }
            indices[..count]
                .iter()
                .map(|&i| sample[i].clone())
                .collect()
        }
        CentreSelection::KmeansPlusPlus => {
            let mut centres = vec![sample[rng.random_range(0..sample.len())].clone()];
            let mut nearest: Vec<f64> = sample.iter().map(|p| distance2(p, &centres[0])).collect();
            while centres.len() < count {
                let total: f64 = nearest.iter().sum();
                let chosen = if total > 0.0 {
                    let mut target = rng.random::<f64>() * total;
                    let mut chosen = sample.len() - 1;
                    for (i, d) in nearest.iter().enumerate() {
                        target -= d;
                        if target <= 0.0 {
                            chosen = i;
                            break;
                        }
                    }
                    chosen
                } else {
                    rng.random_range(0..sample.len())
                };
                let centre = sample[chosen].clone();
                for (d, p) in nearest.iter_mut().zip(&sample) {
                    *d = d.min(distance2(p, &centre));
                }
                centres.push(centre);
            }
            // Lloyd iterations refine the seeding.
            let dim = centres[0].len();
            for _ in 0..10 {
                let mut sums = vec![vec![0.0; dim]; count];
                let mut counts = vec![0usize; count];
                for p in &sample {
                    let best = (0..count)
                        .min_by(|&a, &b| {
                            distance2(p, &centres[a]).total_cmp(&distance2(p, &centres[b]))
                        })
                        .unwrap_or(0);
                    counts[best] += 1;
                    sums[best]
                        .iter_mut()
                        .zip(p.iter())
                        .for_each(|(s, v)| *s += v);
                }
                for k in 0..count {
                    if counts[k] > 0 {
                        centres[k] = sums[k].iter().map(|s| s / counts[k] as f64).collect();
                    }
                }
            }
            centres
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pose-frame lifting with every reframable kind of observable, and column scales
    /// other than 1 (as a fit leaves them).
    fn reframable_lifting() -> Lifting {
        let spec = ModelSpec {
            frame: Frame::Pose,
            frame_lags: vec![0],
            ..ModelSpec::with_observables(vec![
                Observable::Output,
                Observable::Constant,
                Observable::SinCos {
                    components: vec![2],
                },
                Observable::OutputDelays {
                    components: vec![1, 0, 2],
                    delays: 2,
                },
                Observable::OutputDifferences {
                    components: vec![0, 1, 2],
                    lags: 2,
                },
                Observable::InputDelays {
                    components: vec![1],
                    delays: 3,
                },
                Observable::FilteredInputs {
                    components: vec![0],
                    time_constants: vec![0.2],
                    window_factor: 3.0,
                },
                Observable::InputTrig {
                    input: 0,
                    angle: 2,
                    time_constant: None,
                    window_factor: 3.0,
                },
            ])
        };
        let mut lifting = Lifting::unfitted(&spec, 0.1, 3, 2).expect("valid");
        lifting.column_scale = (0..lifting.lifted_dim())
            .map(|i| 0.5 + 0.25 * i as f64)
            .collect();
        lifting
    }

    #[test]
    fn moving_a_lift_to_another_frame_equals_lifting_in_that_frame() {
        let lifting = reframable_lifting();
        let map = lifting
            .frame_map()
            .expect("reframable")
            .expect("pose frame");
        let h = lifting.history();
        let outputs: Vec<Vec<f64>> = (0..=h)
            .map(|k| {
                let k = k as f64;
                vec![2.0 + 0.5 * k, -1.0 + 0.1 * k * k, 0.3 + 0.05 * k]
            })
            .collect();
        let inputs: Vec<Vec<f64>> = (0..h).map(|k| vec![5.0, 0.02 * k as f64]).collect();
        let (o1, o2) = (Pose::new(1.0, 2.0, 0.4), Pose::new(3.0, -0.5, -0.9));
        let (mut z, _) = lifting.lift(&outputs, &inputs, Some(o1)).expect("lift");
        let expected_in_o1 = z.clone();
        let (expected, _) = lifting.lift(&outputs, &inputs, Some(o2)).expect("lift");
        map.apply(o2.to_frame(o1), &mut z).expect("apply");
        for (i, (a, b)) in z.iter().zip(&expected).enumerate() {
            assert!((a - b).abs() < 1e-12, "coordinate {i}: {a} vs {b}");
        }
        // The constant (index 3), 3 steering delays and 1 filtered speed (indices 18..22)
        // depend on the inputs alone: the lift does not change when the outputs do.
        assert_eq!(map.input_only(), &[3, 18, 19, 20, 21]);
        let moved: Vec<Vec<f64>> = outputs
            .iter()
            .map(|y| vec![y[0] + 1.0, -y[1], 2.0])
            .collect();
        let (other, _) = lifting.lift(&moved, &inputs, Some(o1)).expect("lift");
        for &i in map.input_only() {
            assert_eq!(other[i], expected_in_o1[i], "coordinate {i}");
        }
    }

    #[test]
    fn observables_without_a_frame_map_are_refused_by_name() {
        let refused = [
            Observable::SinCos {
                components: vec![0],
            },
            Observable::Polynomial {
                degree: 2,
                components: vec![0, 1],
            },
            Observable::OutputDelays {
                components: vec![0],
                delays: 2,
            },
        ];
        for observable in refused {
            let spec = ModelSpec {
                frame: Frame::Pose,
                ..ModelSpec::with_observables(vec![Observable::Output, observable.clone()])
            };
            let lifting = Lifting::unfitted(&spec, 0.1, 3, 2).expect("valid");
            match lifting.frame_map() {
                Err(KoopmanError::InvalidSetting { name, .. }) => {
                    assert_eq!(name, "observables[1]", "{observable:?}");
                }
                other => panic!("{observable:?}: {other:?}"),
            }
        }
        let world = Lifting::unfitted(
            &ModelSpec::with_observables(vec![Observable::Output]),
            0.1,
            3,
            2,
        )
        .expect("valid");
        assert_eq!(world.frame_map().expect("world"), None);
    }

    #[test]
    fn monomials_count_matches_binomial() {
        // Monomials of degree 2..=3 in 3 variables: C(4,2) + C(5,2) = 6 + 10.
        assert_eq!(monomials(3, 3).len(), 16);
        assert_eq!(monomials(1, 2), vec![vec![2]]);
        assert_eq!(monomials(2, 2), vec![vec![2, 0], vec![1, 1], vec![0, 2]]);
    }

    #[test]
    fn filtered_input_follows_recursion() {
        let spec = ModelSpec {
            scaling: Scaling::None,
            ..ModelSpec::with_observables(vec![Observable::FilteredInputs {
                components: vec![0],
                time_constants: vec![0.1],
                window_factor: 3.0,
            }])
        };
        let lifting = Lifting::unfitted(&spec, 0.05, 1, 1).expect("valid");
        assert_eq!(lifting.history(), 6);
        let inputs: Vec<Vec<f64>> = (0..6).map(|k| vec![k as f64]).collect();
        let outputs = vec![vec![0.0]; 7];
        let (z, _) = lifting.lift(&outputs, &inputs, None).expect("lift");
        let a = (-0.5f64).exp();
        let mut expected = 0.0;
        for k in 1..6 {
            expected = a * expected + (1.0 - a) * k as f64;
        }
        assert!((z[0] - expected).abs() < 1e-12);
    }
}
