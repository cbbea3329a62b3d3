//! Exact Euclidean distance transform (Felzenszwalb and Huttenlocher, "Distance Transforms of
//! Sampled Functions", 2012): for every cell, the squared distance in cells to the nearest seed
//! cell, in time linear in the number of cells whatever the distance.
//!
//! The cost map inflates obstacles by the vehicle's radius and biological cells by their
//! clearance. Stamping a disc around every seed costs seeds × disc area, which a large radius
//! (or a tiny resolution) makes unbounded; the transform does not depend on the radius. It is
//! two passes of a 1-D lower envelope of parabolas, written here (about 40 lines, checked
//! against brute force by a property test) rather than taken from `imageproc`, which would
//! bring `image` and `rayon` into a crate meant to stay light.

/// Squared distance given to a cell with no seed in reach; larger than any real one.
const FAR: f64 = 1e30;

/// Squared distance, in cells², from each cell of a `width` x `height` row-major grid to the
/// nearest cell where `seed` is true; `None` where there is no seed at all.
pub(crate) fn squared_distances(seed: &[bool], width: usize, height: usize) -> Option<Vec<f64>> {
    if !seed.contains(&true) {
        return None;
    }
    let mut d: Vec<f64> = seed.iter().map(|&s| if s { 0.0 } else { FAR }).collect();
    let mut column = vec![0.0; height];
    let mut out = vec![0.0; height.max(width)];
    let mut scratch = Envelope::with_capacity(height.max(width));
    for col in 0..width {
        for (row, v) in column.iter_mut().enumerate() {
            *v = d[row * width + col];
        }
        scratch.transform(&column, &mut out[..height]);
        for row in 0..height {
            d[row * width + col] = out[row];
        }
    }
    for row in d.chunks_mut(width) {
        scratch.transform(row, &mut out[..width]);
        row.copy_from_slice(&out[..width]);
    }
    Some(d)
}

/// The lower envelope of the parabolas `(q - p)² + f(p)`, reused between lines.
struct Envelope {
    /// Positions of the parabolas in the envelope.
    vertex: Vec<usize>,
    /// Where each parabola of the envelope starts to be the lowest.
    start: Vec<f64>,
}

impl Envelope {
    fn with_capacity(n: usize) -> Self {
        Self {
            vertex: vec![0; n],
            start: vec![0.0; n + 1],
        }
    }

    /// `out[q] = min_p (q - p)² + f[p]`.
    fn transform(&mut self, f: &[f64], out: &mut [f64]) {
        let n = f.len();
        if n == 0 {
            return;
        }
        let sq = |p: usize| (p * p) as f64;
        let mut k = 0;
        self.vertex[0] = 0;
        self.start[0] = f64::NEG_INFINITY;
        self.start[1] = f64::INFINITY;
        for q in 1..n {
            loop {
                let p = self.vertex[k];
                let s = ((f[q] + sq(q)) - (f[p] + sq(p))) / (2.0 * (q - p) as f64);
                if s <= self.start[k] {
                    // k > 0 here: start[0] is minus infinity.
                    k -= 1;
                } else {
                    k += 1;
                    self.vertex[k] = q;
                    self.start[k] = s;
                    self.start[k + 1] = f64::INFINITY;
                    break;
                }
            }
        }
        k = 0;
        for (q, o) in out.iter_mut().enumerate() {
            while self.start[k + 1] < q as f64 {
                k += 1;
            }
            let p = self.vertex[k];
            let dq = q.abs_diff(p) as f64;
            *o = dq * dq + f[p];
        }
    }
}

/// Whether a squared distance from [`squared_distances`] is a real one.
pub(crate) fn is_near(squared: f64) -> bool {
    squared < FAR / 2.0
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn brute_force(seed: &[bool], width: usize) -> Vec<f64> {
        let cells: Vec<(usize, usize)> = (0..seed.len())
            .filter(|&i| seed[i])
            .map(|i| (i % width, i / width))
            .collect();
        (0..seed.len())
            .map(|i| {
                let (x, y) = (i % width, i / width);
                cells
                    .iter()
                    .map(|&(a, b)| (x.abs_diff(a).pow(2) + y.abs_diff(b).pow(2)) as f64)
                    .fold(f64::INFINITY, f64::min)
            })
            .collect()
    }

    proptest! {
        #[test]
        fn the_transform_is_the_brute_force_distance(
            (width, seed) in (1usize..24, 1usize..24).prop_flat_map(|(w, h)| {
                (Just(w), proptest::collection::vec(proptest::bool::weighted(0.08), w * h))
            })
        ) {
            let height = seed.len() / width;
            match squared_distances(&seed, width, height) {
                None => prop_assert!(!seed.contains(&true)),
                Some(d) => prop_assert_eq!(d, brute_force(&seed, width)),
            }
        }
    }

    #[test]
    fn one_seed_gives_the_distance_to_it_everywhere() {
        let mut seed = vec![false; 7 * 5];
        seed[2 * 7 + 3] = true;
        let d = squared_distances(&seed, 7, 5).unwrap_or_default();
        assert_eq!(d[0], 13.0);
        assert_eq!(d[2 * 7 + 3], 0.0);
        assert_eq!(d[4 * 7 + 6], 13.0);
        assert!(d.iter().all(|&v| is_near(v)));
    }
}
