//! The base velocity averaged over the last gait cycle (a `proprio` observation): a ring buffer
//! with a running sum, so that each step costs O(1) whatever the window.

/// Mean of the last `len` velocity samples `(vx, vy, ωz)`; samples not yet seen count as zero.
#[derive(Clone, Debug)]
pub struct VelocityWindow {
    ring: Vec<[f64; 3]>,
    len: usize,
    pos: usize,
    sum: [f64; 3],
}

impl VelocityWindow {
    /// A window that can hold up to `capacity` samples (at least one).
    pub fn new(capacity: usize) -> Self {
        Self {
            ring: vec![[0.0; 3]; capacity.max(1)],
            len: 1,
            pos: 0,
            sum: [0.0; 3],
        }
    }

    /// Empties the window and sets its length (clamped to `1..=capacity`).
    pub fn reset(&mut self, len: usize) {
        self.len = len.clamp(1, self.ring.len());
        self.ring.iter_mut().for_each(|v| *v = [0.0; 3]);
        self.pos = 0;
        self.sum = [0.0; 3];
    }

    /// Adds a sample, dropping the oldest.
    pub fn push(&mut self, v: [f64; 3]) {
        let old = self.ring[self.pos];
        for k in 0..3 {
            self.sum[k] += v[k] - old[k];
        }
        self.ring[self.pos] = v;
        self.pos = (self.pos + 1) % self.len;
    }

    /// The mean over the window.
    pub fn mean(&self) -> [f64; 3] {
        let inv = 1.0 / self.len as f64;
        [self.sum[0] * inv, self.sum[1] * inv, self.sum[2] * inv]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn averages_the_last_len_samples() {
        let mut w = VelocityWindow::new(5);
        w.reset(3);
        w.push([3.0, 0.0, 0.0]);
        assert_eq!(w.mean(), [1.0, 0.0, 0.0], "unseen samples count as zero");
        w.push([6.0, 3.0, 0.0]);
        w.push([9.0, 0.0, -3.0]);
        w.push([12.0, 0.0, 0.0]);
        assert_eq!(w.mean(), [9.0, 1.0, -1.0]);
        w.reset(10);
        assert_eq!(w.mean(), [0.0; 3]);
        for _ in 0..7 {
            w.push([1.0, 1.0, 1.0]);
        }
        assert_eq!(w.mean(), [1.0; 3], "the length is clamped to the capacity");
    }
}
