//! The open list: buckets of keys, popped bucket by bucket in key order and last in, first out
//! within a bucket.
//!
//! A* with a consistent heuristic pops `f` in non-decreasing order. Keys are spread into
//! buckets of width [`BUCKET_WIDTH`] on a ring, so a push and a pop are each a `Vec` push or
//! pop. Order inside a bucket is not kept: the search (`astar.rs`) stays exact because it
//! reopens a state when it finds a better `g` and stops only once the current bucket's lower
//! edge reaches the best goal cost, not when it first pops the goal. This replaced a version
//! that kept each bucket as a binary heap (exact order; 30 % of the semantic search's time went
//! to heap pops and heapify), which had itself replaced the `radix-heap` crate (its buckets by
//! leading bit of an `f64` key are redistributed many times per entry when keys are irrational,
//! as Euclidean ones are). Keys beyond the ring wait in an overflow list until the ring reaches
//! them.

/// Bucket width in key units (cells). On the 1000 x 1000 bench, widths from 1/4 to 1/64 were
/// within noise of each other and about 7 % faster than 1/256 (fewer, fuller buckets); at 1/32
/// re-expansions stay at 0.1 % (1/4: 2 %).
const BUCKET_WIDTH: f64 = 1.0 / 32.0;
/// Ring length: keys up to 512 cells above the current bucket go straight to their bucket.
const RING: usize = 16384;

/// An entry: the `g` it was pushed with (so the search can tell a stale entry) and the state.
type Entry = (f64, u32);

/// What [`BucketQueue::pop`] returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Popped {
    /// The lower edge of the entry's bucket: no key left in the queue is below it.
    pub floor: f64,
    pub g: f64,
    pub value: u32,
}

#[derive(Debug)]
pub(crate) struct BucketQueue {
    /// 1 / bucket width: [`BUCKET_WIDTH`] but in tests, which widen buckets to scramble the
    /// order and so exercise the search's reopening.
    inverse_width: f64,
    /// Bucket index (key / width) of the current bucket.
    base: i64,
    current: Vec<Entry>,
    /// `ring[b % RING]` holds keys of bucket `b`, for `base < b < base + RING`.
    ring: Vec<Vec<Entry>>,
    /// In-ring entries, current bucket excluded.
    in_ring: usize,
    overflow: Vec<(i64, Entry)>,
    /// The least bucket in `overflow`.
    overflow_min: i64,
}

/// The ring slot of bucket `b` (buckets are never negative: keys are).
fn slot_of(b: i64) -> usize {
    // Cast: the remainder is below RING.
    b.rem_euclid(RING as i64) as usize
}

impl Default for BucketQueue {
    fn default() -> Self {
        Self::with_width(BUCKET_WIDTH)
    }
}

impl BucketQueue {
    pub(crate) fn with_width(width: f64) -> Self {
        Self {
            inverse_width: 1.0 / width,
            base: i64::MIN,
            current: Vec::new(),
            ring: Vec::new(),
            in_ring: 0,
            overflow: Vec::new(),
            overflow_min: i64::MAX,
        }
    }

    fn bucket_of(&self, key: f64) -> i64 {
        // Cast: keys are finite, non-negative path costs, far below i64's range in buckets, so
        // the truncating cast is the floor (`f64::floor` is a library call here, in the hot
        // path).
        (key * self.inverse_width) as i64
    }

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
    }

    /// Pushes `value` (reached with cost `g`) under `key >= 0`. A key below the current bucket
    /// joins the current bucket: that absorbs the last-ulp rounding of `g + h`, and keeps the
    /// queue usable under the inconsistent Manhattan heuristic.
    pub(crate) fn push(&mut self, key: f64, g: f64, value: u32) {
        let b = self.bucket_of(key);
        if self.base == i64::MIN {
            self.base = b;
        }
        self.place(b, (g, value));
    }

    /// Files an entry of bucket `b`: the current bucket, its ring slot, or the overflow.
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

    /// The last entry pushed into the least non-empty bucket.
    pub(crate) fn pop(&mut self) -> Option<Popped> {
        loop {
            if let Some((g, value)) = self.current.pop() {
                return Some(Popped {
                    // Cast: bucket indices are far below 2^53.
                    floor: self.base as f64 / self.inverse_width,
                    g,
                    value,
                });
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
                    self.in_ring -= self.ring[slot].len();
                    // The emptied current buffer becomes the slot's, so no buffer is freed.
                    std::mem::swap(&mut self.current, &mut self.ring[slot]);
                }
                _ if self.overflow.is_empty() => return None,
                _ => {
                    // The ring is empty below the overflow's least bucket: move the ring there
                    // and take in what now fits.
                    self.base = self.overflow_min;
                    self.overflow_min = i64::MAX;
                    let slot = slot_of(self.base);
                    self.in_ring -= self.ring[slot].len();
                    std::mem::swap(&mut self.current, &mut self.ring[slot]);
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
        /// Interleaved pushes (each at least the last floor popped) and pops: every entry comes
        /// out once, each pop's floor is at most its key and at least every earlier floor, and
        /// no key left in the queue is below it; across buckets, the ring's wrap and the
        /// overflow.
        #[test]
        fn pops_bucket_by_bucket(ops in prop::collection::vec((0.0f64..200.0, any::<bool>()), 1..400)) {
            let mut q = BucketQueue::default();
            q.clear();
            // The first key sets the first bucket; the search's first key (the start's) is its
            // least.
            q.push(0.0, 0.0, u32::MAX);
            let mut left: Vec<(f64, u32)> = vec![(0.0, u32::MAX)];
            let mut floor = 0.0f64;
            let check = |q: &mut BucketQueue, left: &mut Vec<(f64, u32)>, floor: &mut f64| {
                let p = q.pop().ok_or_else(|| TestCaseError::fail("queue empty"))?;
                let i = left.iter().position(|&(_, v)| v == p.value)
                    .ok_or_else(|| TestCaseError::fail("unknown value"))?;
                let (key, _) = left.swap_remove(i);
                prop_assert!(p.floor <= key && key - p.floor < BUCKET_WIDTH * 1.000_001);
                prop_assert_eq!(p.g, key / 2.0);
                prop_assert!(p.floor >= *floor);
                prop_assert!(left.iter().all(|&(k, _)| k >= p.floor));
                *floor = p.floor;
                Ok(())
            };
            for (i, &(delta, pop)) in ops.iter().enumerate() {
                if pop && !left.is_empty() {
                    check(&mut q, &mut left, &mut floor)?;
                } else {
                    // Mostly near the floor, sometimes far beyond the ring.
                    let key = floor + if i % 7 == 0 { delta * 10.0 } else { delta / 50.0 };
                    q.push(key, key / 2.0, i as u32);
                    left.push((key, i as u32));
                }
            }
            while !left.is_empty() {
                check(&mut q, &mut left, &mut floor)?;
            }
            prop_assert_eq!(q.pop(), None);
        }
    }
}
