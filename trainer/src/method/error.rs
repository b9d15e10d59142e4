//! Why a recipe could not be built or could not compute a batch's loss.

use crate::loss::LossError;
use crate::sparse::SparseError;

/// A recipe's error, with its cause kept: a loss term's error stays a [`LossError`].
#[derive(Debug, thiserror::Error)]
pub enum MethodError {
    /// The run's configuration cannot be trained (retrying gives the same answer).
    #[error("invalid run config: {field}: {detail}")]
    Config {
        /// The offending field of the run spec.
        field: &'static str,
        /// What is wrong with it.
        detail: String,
    },
    /// A loss term rejected its inputs.
    #[error("{term}: {source}")]
    Loss {
        /// The term, as in [`super::Terms::parts`].
        term: &'static str,
        /// What the term said.
        source: LossError,
    },
    /// A forward pass's sparse operation rejected its input.
    #[error(transparent)]
    Sparse(#[from] SparseError),
    /// The recipe's state in a checkpoint could not be restored.
    #[error("checkpoint: {0}")]
    State(String),
}

impl MethodError {
    /// A config error.
    pub fn config(field: &'static str, detail: impl Into<String>) -> Self {
        MethodError::Config { field, detail: detail.into() }
    }

    /// The wire's failure kind: a config problem is not retried, a corrupt state is the
    /// checkpoint's, anything else is an internal error (the batch and the network disagree).
    pub fn failure_kind(&self) -> protocol::FailureKind {
        use protocol::FailureKind as K;
        match self {
            MethodError::Config { .. }
            | MethodError::Loss { source: LossError::Config { .. }, .. } => K::InvalidConfig,
            MethodError::Loss { source: LossError::Corrupt { .. }, .. } | MethodError::State(_) => {
                K::Checkpoint
            }
            MethodError::Loss { .. } | MethodError::Sparse(_) => K::Internal,
        }
    }
}
