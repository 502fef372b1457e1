//! Rows of a table picked by index: a minibatch of a rollout, for an op that reads its rows in
//! place instead of from a gathered copy.
//!
//! Why: a minibatch of the 50-frame history is 6144 rows of 14 KB (86 MB). Gathered into a
//! tensor first, every byte was written once more and read back by the history encoder, and
//! the gather took about a tenth of a PPO update at two threads (`dppo bench learn`). The
//! history encoder's first op copies each block of rows from the table into a buffer that stays
//! in cache ([`kernels::conv_chain_rows`](crate::kernels::conv_chain_rows)).

use std::sync::Arc;

use candle_core::{Device, Tensor};
use dppo_vecenv::SignedPermutation;

use crate::{Error, Result};

/// Rows `picks[start..start + len]` of a row-major table of `width` values a row. With a
/// mirror, the view is twice as long: the picked rows, then the same rows mapped by the mirror
/// (a batch and its mirror image, for symmetry augmentation); `start` and `len` count rows of
/// that doubled sequence.
#[derive(Clone, Debug)]
pub struct IndexedRows {
    table: Arc<Vec<f32>>,
    width: usize,
    picks: Arc<[u32]>,
    mirror: Option<Arc<SignedPermutation>>,
    start: usize,
    len: usize,
}

impl IndexedRows {
    /// Every picked row (then, with `mirror`, every mirrored one). Errors if the table is not
    /// whole rows, a pick is out of range or the mirror is not `width` wide.
    pub fn new(
        table: Arc<Vec<f32>>,
        width: usize,
        picks: Arc<[u32]>,
        mirror: Option<Arc<SignedPermutation>>,
    ) -> Result<Self> {
        if width == 0 || !table.len().is_multiple_of(width) {
            return Err(Error::Config(format!(
                "indexed rows: a table of {} values is not rows of {width}",
                table.len()
            )));
        }
        let rows = table.len() / width;
        if let Some(&bad) = picks.iter().find(|&&i| i as usize >= rows) {
            return Err(Error::Config(format!(
                "indexed rows: row {bad} picked from a table of {rows}"
            )));
        }
        if let Some(m) = &mirror
            && m.len() != width
        {
            return Err(Error::Config(format!(
                "indexed rows: a mirror of {} values for rows of {width}",
                m.len()
            )));
        }
        let len = picks.len() * (1 + mirror.is_some() as usize);
        Ok(Self {
            table,
            width,
            picks,
            mirror,
            start: 0,
            len,
        })
    }

    /// Rows in the view.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True if the view has no row.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Values per row.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Rows `start..start + len` of this view.
    pub fn narrow(&self, start: usize, len: usize) -> Result<Self> {
        if start + len > self.len {
            return Err(Error::Config(format!(
                "indexed rows: rows {start}..{} of a view of {}",
                start + len,
                self.len
            )));
        }
        Ok(Self {
            start: self.start + start,
            len,
            ..self.clone()
        })
    }

    /// Copies rows `first..` of the view into `out` (as many as it holds: a multiple of the
    /// width).
    ///
    /// # Panics
    /// If `out` holds more rows than the view has from `first` on.
    pub fn copy_rows(&self, first: usize, out: &mut [f32]) {
        let (d, n) = (self.width, self.picks.len());
        assert!(
            first + out.len() / d <= self.len,
            "indexed rows: copy past the view"
        );
        for (r, dst) in out.chunks_exact_mut(d).enumerate() {
            let k = self.start + first + r;
            let i = self.picks[k % n.max(1)] as usize;
            let src = &self.table[i * d..(i + 1) * d];
            match &self.mirror {
                Some(m) if k >= n => m.apply(src, dst),
                _ => dst.copy_from_slice(src),
            }
        }
    }

    /// The view as a `[len, width]` f32 tensor (a gathered copy).
    pub fn to_tensor(&self) -> Result<Tensor> {
        let mut v = vec![0.0f32; self.len * self.width];
        self.copy_rows(0, &mut v);
        Ok(Tensor::from_vec(v, (self.len, self.width), &Device::Cpu)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> Arc<Vec<f32>> {
        Arc::new((0..12).map(|v| v as f32).collect()) // 4 rows of 3
    }

    #[test]
    fn picks_rows_and_their_mirror_images_and_narrows() {
        let m = SignedPermutation {
            src: vec![2, 1, 0],
            sign: vec![-1.0, 1.0, -1.0],
        };
        let v = IndexedRows::new(table(), 3, Arc::from([2u32, 0]), Some(Arc::new(m))).unwrap();
        assert_eq!(v.len(), 4);
        assert_eq!(
            v.to_tensor().unwrap().to_vec2::<f32>().unwrap(),
            [
                [6.0, 7.0, 8.0],
                [0.0, 1.0, 2.0],
                [-8.0, 7.0, -6.0],
                [-2.0, 1.0, 0.0]
            ]
        );
        let tail = v.narrow(1, 2).unwrap();
        assert_eq!(
            tail.to_tensor().unwrap().to_vec2::<f32>().unwrap(),
            [[0.0, 1.0, 2.0], [-8.0, 7.0, -6.0]]
        );
        let mut one = [0.0f32; 3];
        tail.copy_rows(1, &mut one);
        assert_eq!(one, [-8.0, 7.0, -6.0]);
        assert!(v.narrow(3, 2).is_err());
    }

    #[test]
    fn rejects_picks_out_of_range_and_ragged_tables() {
        assert!(IndexedRows::new(table(), 3, Arc::from([4u32]), None).is_err());
        assert!(IndexedRows::new(table(), 5, Arc::from([0u32]), None).is_err());
        assert!(IndexedRows::new(table(), 3, Arc::from([3u32, 0]), None).is_ok());
    }
}
