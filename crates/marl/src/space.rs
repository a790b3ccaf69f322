//! Observation and action spaces.

/// A space of observations or actions, in Gymnasium's terms.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Space {
    /// One choice among `n`: an index in `0..n`.
    Discrete(usize),
    /// Independent choices, one per branch: index `k` in `0..nvec[k]` (ML-Agents' branches).
    MultiDiscrete(Vec<usize>),
    /// A box of real vectors with per-component bounds (`low[i] <= x[i] <= high[i]`; infinite
    /// bounds allowed).
    Box {
        /// Lower bounds.
        low: Vec<f32>,
        /// Upper bounds.
        high: Vec<f32>,
    },
}

impl Space {
    /// A box of dimension `dim` with the same bounds on every component.
    pub fn uniform_box(dim: usize, low: f32, high: f32) -> Space {
        Space::Box {
            low: vec![low; dim],
            high: vec![high; dim],
        }
    }

    /// The branch sizes of a discrete space (one branch for `Discrete`); empty for a box.
    pub fn branches(&self) -> &[usize] {
        match self {
            Space::Discrete(n) => std::slice::from_ref(n),
            Space::MultiDiscrete(nvec) => nvec,
            Space::Box { .. } => &[],
        }
    }

    /// How many integers one element of the space takes in a flat action buffer.
    pub fn discrete_width(&self) -> usize {
        self.branches().len()
    }

    /// How many reals one element of the space takes in a flat buffer (0 for discrete spaces).
    pub fn continuous_width(&self) -> usize {
        match self {
            Space::Box { low, .. } => low.len(),
            _ => 0,
        }
    }
}
