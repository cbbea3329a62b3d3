//! The open list: an exact priority queue for keys that never fall below the last one popped.
//!
//! A* with a consistent heuristic pops `f` in non-decreasing order. Keys are spread into
//! buckets of width [`BUCKET_WIDTH`] on a ring; only the current bucket is kept as a binary
//! heap, so a push is a `Vec` push and a pop sifts a heap of a few dozen entries that stays in
//! L1. Order is exact: within a bucket the heap orders by the key itself. Keys beyond the ring
//! wait in an overflow list until the ring reaches them. It replaced the `radix-heap` crate,
//! whose buckets by leading bit of an `f64` key are redistributed many times per entry when keys
//! are irrational (Euclidean): on the 1000 x 1000 bench the semantic search went from 98 to
//! 80 ms. The radix heap was faster on octile's many equal keys (plain octile 29 against 38 ms),
//! not on the default Euclidean (70 against 60 ms).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Bucket width in key units (cells): a few dozen entries per bucket on a 20 % obstacle grid.
const BUCKET_WIDTH: f64 = 1.0 / 256.0;
/// Ring length: keys up to 64 cells above the current bucket go straight to their bucket.
const RING: usize = 16384;

/// An entry: the key's bits (non-negative floats order like their bits) and the value.
type Entry = Reverse<(u64, u32)>;

#[derive(Debug, Default)]
pub(crate) struct MonotoneQueue {
    /// Bucket index (key / width) of the current bucket.
    base: i64,
    current: BinaryHeap<Entry>,
    /// `ring[b % RING]` holds keys of bucket `b`, for `base < b < base + RING`.
    ring: Vec<Vec<Entry>>,
    /// In-ring entries, current bucket excluded.
    in_ring: usize,
    overflow: Vec<(i64, Entry)>,
    /// The least bucket in `overflow`.
    overflow_min: i64,
    /// The last key popped; later keys are raised to it.
    top: f64,
}

/// The ring slot of bucket `b` (buckets are never negative: keys are).
fn slot_of(b: i64) -> usize {
    // Cast: the remainder is below RING.
    b.rem_euclid(RING as i64) as usize
}

fn bucket_of(key: f64) -> i64 {
    // Cast: keys are finite, non-negative path costs, far below i64's range in buckets, so the
    // truncating cast is the floor (`f64::floor` is a library call here, in the hot path).
    (key * (1.0 / BUCKET_WIDTH)) as i64
}

impl MonotoneQueue {
    pub(crate) fn clear(&mut self) {
        self.current.clear();
        if self.ring.len() != RING {
            self.ring = (0..RING).map(|_| Vec::new()).collect();
        }
        if self.in_ring > 0 {
            self.ring.iter_mut().for_each(Vec::clear);
        }
        self.in_ring = 0;
        self.overflow.clear();
        self.overflow_min = i64::MAX;
        self.base = i64::MIN;
        self.top = 0.0;
    }

    /// Pushes `value` with `key >= 0`; a key below the last one popped is raised to it (that
    /// absorbs the last-ulp rounding of `g + h`, and keeps an inconsistent heuristic usable).
    pub(crate) fn push(&mut self, key: f64, value: u32) {
        let key = key.max(self.top);
        let entry = Reverse((key.to_bits(), value));
        let b = bucket_of(key);
        if self.base == i64::MIN {
            self.base = b;
        }
        self.place(b, entry);
    }

    /// Files an entry of bucket `b >= base`: the current heap, its ring slot, or the overflow.
    fn place(&mut self, b: i64, entry: Entry) {
        if b <= self.base {
            self.current.push(entry);
        } else if b - self.base < RING as i64 {
            self.ring[slot_of(b)].push(entry);
            self.in_ring += 1;
        } else {
            self.overflow_min = self.overflow_min.min(b);
            self.overflow.push((b, entry));
        }
    }

    /// The entry of least key, with its key.
    pub(crate) fn pop(&mut self) -> Option<(f64, u32)> {
        loop {
            if let Some(Reverse((bits, value))) = self.current.pop() {
                self.top = f64::from_bits(bits);
                return Some((self.top, value));
            }
            let next_in_ring = (self.in_ring > 0)
                .then(|| {
                    (1..RING as i64)
                        .map(|d| self.base + d)
                        .find(|&b| !self.ring[slot_of(b)].is_empty())
                })
                .flatten();
            match next_in_ring {
                Some(b) if b < self.overflow_min => {
                    self.base = b;
                    let slot = slot_of(b);
                    let bucket = std::mem::take(&mut self.ring[slot]);
                    self.in_ring -= bucket.len();
                    // Reuse the heap's buffer for the ring slot, and the slot's for the heap.
                    let mut spare = std::mem::take(&mut self.current).into_vec();
                    spare.clear();
                    self.ring[slot] = spare;
                    self.current = BinaryHeap::from(bucket);
                }
                _ if self.overflow.is_empty() => return None,
                _ => {
                    // The ring is empty below the overflow's least bucket: move the ring there
                    // and take in what now fits.
                    self.base = self.overflow_min;
                    self.overflow_min = i64::MAX;
                    let slot = slot_of(self.base);
                    self.in_ring -= self.ring[slot].len();
                    self.current.extend(self.ring[slot].drain(..));
                    for (b, entry) in std::mem::take(&mut self.overflow) {
                        self.place(b, entry);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Interleaved pushes (each at least the last key popped) and pops come out exactly in
        /// key order, across buckets, the ring's wrap and the overflow.
        #[test]
        fn pops_in_key_order(ops in prop::collection::vec((0.0f64..200.0, any::<bool>()), 1..400)) {
            let mut q = MonotoneQueue::default();
            q.clear();
            let mut reference: Vec<f64> = Vec::new();
            let mut top = 0.0f64;
            for (i, &(delta, pop)) in ops.iter().enumerate() {
                if pop && !reference.is_empty() {
                    reference.sort_by(|a, b| b.total_cmp(a));
                    let want = reference.pop().unwrap_or_default();
                    let (got, _) = q.pop().ok_or_else(|| TestCaseError::fail("queue empty"))?;
                    prop_assert_eq!(got, want);
                    top = got;
                } else {
                    // Mostly near the top, sometimes far beyond the ring.
                    let key = top + if i % 7 == 0 { delta * 10.0 } else { delta / 50.0 };
                    q.push(key, i as u32);
                    reference.push(key);
                }
            }
            reference.sort_by(|a, b| b.total_cmp(a));
            while let Some(want) = reference.pop() {
                prop_assert_eq!(q.pop().map(|(k, _)| k), Some(want));
            }
            prop_assert_eq!(q.pop(), None);
        }
    }
}
