//! One observation group of a batch as a network receives it: a tensor, or rows picked by
//! index from a table ([`IndexedRows`]), which the history encoder reads in place.

use candle_core::Tensor;

use crate::{IndexedRows, Result};

/// A batch of one observation group, `[n, width]`.
#[derive(Clone, Debug)]
pub enum GroupBatch {
    /// The rows as a tensor.
    Tensor(Tensor),
    /// Rows picked from a table: read in place by a history encoder, gathered into a tensor
    /// for every other use.
    Indexed(IndexedRows),
}

impl GroupBatch {
    /// Rows in the batch.
    pub fn rows(&self) -> Result<usize> {
        Ok(match self {
            Self::Tensor(t) => t.dims2()?.0,
            Self::Indexed(r) => r.len(),
        })
    }

    /// Rows `start..start + len`.
    pub fn narrow(&self, start: usize, len: usize) -> Result<Self> {
        Ok(match self {
            Self::Tensor(t) => Self::Tensor(t.narrow(0, start, len)?),
            Self::Indexed(r) => Self::Indexed(r.narrow(start, len)?),
        })
    }

    /// The batch as a tensor (a gathered copy for indexed rows).
    pub fn to_tensor(&self) -> Result<Tensor> {
        match self {
            Self::Tensor(t) => Ok(t.clone()),
            Self::Indexed(r) => r.to_tensor(),
        }
    }
}

impl From<Tensor> for GroupBatch {
    fn from(t: Tensor) -> Self {
        Self::Tensor(t)
    }
}
