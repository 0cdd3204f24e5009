//! Gaussian radial basis layer of eq. (26): centres, widths and the optional bias neuron.

use crate::error::{ObserverError, check_finite, check_len};
use serde::{Deserialize, Serialize};
use tracking_core::CoreError;

/// Where the Gaussian neurons sit in the network input space.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RbfCentres {
    /// The same coordinates along every input dimension, all combinations: the paper's
    /// `c = [-0.5, 0, 0.5]` gives `3^n` neurons for an `n`-dimensional input.
    UniformGrid(Vec<f64>),
    /// One list of coordinates per input dimension, all combinations (a tensor grid whose
    /// size is the product of the list lengths).
    Grid(Vec<Vec<f64>>),
    /// Explicit centre vectors, each of the input dimension.
    Explicit(Vec<Vec<f64>>),
}

impl Default for RbfCentres {
    /// The paper's centres `[-0.5, 0, 0.5]` along every input dimension.
    fn default() -> Self {
        Self::UniformGrid(vec![-0.5, 0.0, 0.5])
    }
}

/// Widths `theta_i` of the Gaussians in eq. (26).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RbfWidths {
    /// One width for every neuron (the paper's 0.2).
    Shared(f64),
    /// One width per neuron, in the order the centres are enumerated.
    PerNeuron(Vec<f64>),
}

impl Default for RbfWidths {
    /// The paper's width 0.2.
    fn default() -> Self {
        Self::Shared(0.2)
    }
}

/// A built Gaussian layer: `gamma_i(xi) = exp(-||xi - c_i||^2 / theta_i^2)` for
/// `i = 1..q` (eq. 26), followed by a constant `1` when the bias neuron is on.
#[derive(Debug, Clone, PartialEq)]
pub struct RbfLayer {
    input_dim: usize,
    /// `q` centres, each of length `input_dim`.
    centres: Vec<Vec<f64>>,
    /// `theta_i^2`, one per centre.
    widths_squared: Vec<f64>,
    bias: bool,
}

impl RbfLayer {
    /// Most neurons of a layer, 1,000,000: each neuron has a weight per channel, and a run
    /// gives one residual per step, at most 1,000,000 (the cap the scenario loader puts on a
    /// run, `tracking::scenario::MAX_RUN_STEPS`); no run can determine a larger network. The
    /// centres and weights are allocated up front, so a grid beyond it (the paper's 3
    /// coordinates along 13 input dimensions already) is refused before it is built.
    pub const MAX_NEURONS: usize = 1_000_000;

    /// Most centre coordinates (neurons times the input dimension) of a layer, 20,000,000:
    /// [`RbfLayer::MAX_NEURONS`] centres of 20 dimensions, past the 19 a grid of two
    /// coordinates per dimension can span within that cap. Each is stored (160 MB at the cap)
    /// and evaluated at every step.
    pub const MAX_COORDINATES: usize = 20_000_000;

    /// Builds the layer for network inputs of dimension `input_dim`.
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`](tracking_core::CoreError::InvalidParameter) for a zero input dimension, an empty grid,
    /// non-positive or non-finite widths, a layer with no neuron at all, or one larger than
    /// [`RbfLayer::MAX_NEURONS`] or [`RbfLayer::MAX_COORDINATES`] (named `centres`);
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) when grid or centre dimensions or the number of widths do
    /// not match; [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite) for a non-finite centre.
    pub fn new(
        input_dim: usize,
        centres: &RbfCentres,
        widths: &RbfWidths,
        bias: bool,
    ) -> Result<Self, ObserverError> {
        if input_dim == 0 {
            return Err(ObserverError::Core(CoreError::InvalidParameter {
                name: "input_dim",
                value: 0.0,
                reason: "the network needs at least one input",
            }));
        }
        if let RbfCentres::Grid(per_dimension) = centres {
            check_len("rbf grid dimensions", input_dim, per_dimension.len())?;
        }
        check_layer_size(input_dim, centres, bias)?;
        let centre_list = match centres {
            RbfCentres::UniformGrid(coordinates) => {
                tensor_grid(&vec![coordinates.clone(); input_dim])?
            }
            RbfCentres::Grid(per_dimension) => tensor_grid(per_dimension)?,
            RbfCentres::Explicit(list) => {
                for centre in list {
                    check_len("rbf centre", input_dim, centre.len())?;
                    check_finite("rbf centre", centre)?;
                }
                list.clone()
            }
        };
        let widths_squared = match widths {
            RbfWidths::Shared(width) => {
                check_width(*width)?;
                vec![width * width; centre_list.len()]
            }
            RbfWidths::PerNeuron(list) => {
                check_len("rbf widths", centre_list.len(), list.len())?;
                for width in list {
                    check_width(*width)?;
                }
                list.iter().map(|w| w * w).collect()
            }
        };
        if centre_list.is_empty() && !bias {
            return Err(ObserverError::Core(CoreError::InvalidParameter {
                name: "neurons",
                value: 0.0,
                reason: "a layer without centres needs the bias neuron",
            }));
        }
        Ok(Self {
            input_dim,
            centres: centre_list,
            widths_squared,
            bias,
        })
    }

    /// Dimension of the network input `xi`.
    pub fn input_dim(&self) -> usize {
        self.input_dim
    }

    /// Number of neurons including the bias: the length of `gamma(xi)`.
    pub fn neurons(&self) -> usize {
        self.centres.len() + usize::from(self.bias)
    }

    /// The Gaussian centres, `q` rows of length `input_dim`.
    pub fn centres(&self) -> &[Vec<f64>] {
        &self.centres
    }

    /// True when a constant `1` neuron follows the Gaussians.
    pub fn has_bias(&self) -> bool {
        self.bias
    }

    /// `gamma(xi)` of eq. (26), each entry in `[0, 1]`, length [`RbfLayer::neurons`].
    ///
    /// # Errors
    /// [`CoreError::Dimension`](tracking_core::CoreError::Dimension) for a wrong input length, [`CoreError::NonFinite`](tracking_core::CoreError::NonFinite)
    /// for a non-finite input.
    pub fn activations(&self, features: &[f64]) -> Result<Vec<f64>, ObserverError> {
        let mut gamma = Vec::with_capacity(self.neurons());
        self.activations_into(features, &mut gamma)?;
        Ok(gamma)
    }

    /// [`RbfLayer::activations`] into `gamma`, reusing its vector (no allocation once it
    /// holds [`RbfLayer::neurons`] entries of capacity).
    ///
    /// # Errors
    /// As [`RbfLayer::activations`].
    pub fn activations_into(
        &self,
        features: &[f64],
        gamma: &mut Vec<f64>,
    ) -> Result<(), ObserverError> {
        check_len("network input", self.input_dim, features.len())?;
        check_finite("network input", features)?;
        gamma.clear();
        gamma.extend(self.centres.iter().zip(&self.widths_squared).map(
            |(centre, width_squared)| {
                let distance_squared: f64 = centre
                    .iter()
                    .zip(features)
                    .map(|(c, x)| (x - c) * (x - c))
                    .sum();
                (-distance_squared / width_squared).exp()
            },
        ));
        if self.bias {
            gamma.push(1.0);
        }
        Ok(())
    }
}

/// Checks that `centres` on an input of `input_dim` dimensions (and the bias neuron when
/// `bias`) stay within [`RbfLayer::MAX_NEURONS`] and [`RbfLayer::MAX_COORDINATES`], from the
/// counts alone: nothing is built.
///
/// # Errors
/// [`CoreError::InvalidParameter`] named `centres`, its value the neurons or coordinates.
pub(crate) fn check_layer_size(
    input_dim: usize,
    centres: &RbfCentres,
    bias: bool,
) -> Result<(), ObserverError> {
    // Counted in floating point, where a grid of astronomically many neurons is a large
    // (or infinite) number rather than an overflow.
    let gaussians = match centres {
        RbfCentres::UniformGrid(coordinates) => (coordinates.len() as f64).powf(input_dim as f64),
        RbfCentres::Grid(per_dimension) => per_dimension.iter().map(|c| c.len() as f64).product(),
        RbfCentres::Explicit(list) => list.len() as f64,
    };
    let neurons = gaussians + f64::from(u8::from(bias));
    if neurons > RbfLayer::MAX_NEURONS as f64 {
        return Err(ObserverError::Core(CoreError::InvalidParameter {
            name: "centres",
            value: neurons,
            reason: "make more than 1000000 neurons (the cap): more weights per channel than \
                     the steps of the longest run (the scenario loader's cap) can determine",
        }));
    }
    let coordinates = gaussians * input_dim as f64;
    if coordinates > RbfLayer::MAX_COORDINATES as f64 {
        return Err(ObserverError::Core(CoreError::InvalidParameter {
            name: "centres",
            value: coordinates,
            reason: "make more than 20000000 centre coordinates (the cap: neurons times the \
                     input dimension, 160 MB to store and evaluate at every step)",
        }));
    }
    Ok(())
}

fn check_width(width: f64) -> Result<(), ObserverError> {
    if width.is_finite() && width > 0.0 {
        Ok(())
    } else {
        Err(ObserverError::Core(CoreError::InvalidParameter {
            name: "rbf width",
            value: width,
            reason: "must be positive and finite",
        }))
    }
}

/// All combinations of the per-dimension coordinates, the last dimension varying fastest.
fn tensor_grid(per_dimension: &[Vec<f64>]) -> Result<Vec<Vec<f64>>, ObserverError> {
    let mut grid: Vec<Vec<f64>> = vec![Vec::new()];
    for coordinates in per_dimension {
        if coordinates.is_empty() {
            return Err(ObserverError::Core(CoreError::InvalidParameter {
                name: "rbf grid coordinates",
                value: 0.0,
                reason: "every grid dimension needs at least one coordinate",
            }));
        }
        check_finite("rbf grid coordinate", coordinates)?;
        grid = grid
            .iter()
            .flat_map(|prefix| {
                coordinates.iter().map(move |c| {
                    let mut point = prefix.clone();
                    point.push(*c);
                    point
                })
            })
            .collect();
    }
    Ok(grid)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn paper_grid_has_nine_neurons_and_known_values() {
        let layer = RbfLayer::new(2, &RbfCentres::default(), &RbfWidths::default(), true).unwrap();
        assert_eq!(layer.neurons(), 10);
        assert_eq!(layer.centres()[0], vec![-0.5, -0.5]);
        assert_eq!(layer.centres()[4], vec![0.0, 0.0]);
        let gamma = layer.activations(&[0.1, 0.0]).unwrap();
        // Centre (0, 0): exp(-0.01 / 0.04); centre (0.5, 0): exp(-0.16 / 0.04).
        assert_abs_diff_eq!(gamma[4], (-0.25f64).exp(), epsilon = 1e-15);
        assert_abs_diff_eq!(gamma[7], (-4.0f64).exp(), epsilon = 1e-15);
        assert_abs_diff_eq!(gamma[9], 1.0, epsilon = 0.0);
    }

    #[test]
    fn per_dimension_grid_and_explicit_centres() {
        let grid = RbfCentres::Grid(vec![vec![0.0, 1.0], vec![-1.0, 0.0, 1.0]]);
        let layer = RbfLayer::new(2, &grid, &RbfWidths::Shared(1.0), false).unwrap();
        assert_eq!(layer.neurons(), 6);
        assert_eq!(layer.centres()[5], vec![1.0, 1.0]);
        let explicit = RbfCentres::Explicit(vec![vec![0.3]]);
        let layer = RbfLayer::new(1, &explicit, &RbfWidths::PerNeuron(vec![0.5]), false).unwrap();
        let gamma = layer.activations(&[0.8]).unwrap();
        assert_abs_diff_eq!(gamma[0], (-1.0f64).exp(), epsilon = 1e-15);
    }

    #[test]
    fn bad_layers_are_typed_errors() {
        assert!(matches!(
            RbfLayer::new(2, &RbfCentres::default(), &RbfWidths::Shared(0.0), true),
            Err(ObserverError::Core(CoreError::InvalidParameter {
                name: "rbf width",
                ..
            }))
        ));
        assert!(matches!(
            RbfLayer::new(
                2,
                &RbfCentres::Explicit(vec![vec![1.0]]),
                &RbfWidths::Shared(1.0),
                true
            ),
            Err(ObserverError::Core(CoreError::Dimension { .. }))
        ));
        assert!(matches!(
            RbfLayer::new(
                1,
                &RbfCentres::Explicit(vec![]),
                &RbfWidths::Shared(1.0),
                false
            ),
            Err(ObserverError::Core(CoreError::InvalidParameter {
                name: "neurons",
                ..
            }))
        ));
        let layer = RbfLayer::new(1, &RbfCentres::default(), &RbfWidths::default(), true).unwrap();
        assert!(matches!(
            layer.activations(&[f64::NAN]),
            Err(ObserverError::Core(CoreError::NonFinite { .. }))
        ));
    }
}
