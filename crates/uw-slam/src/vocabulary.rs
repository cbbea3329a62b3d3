//! Bag of binary words for place recognition (Gálvez-López and Tardós' DBoW2 scheme).
//!
//! A vocabulary tree of `k` branches and `levels` levels is trained by k-majority clustering
//! (k-means with Hamming distance, centres by bitwise majority, k-means++ seeding) of ORB
//! descriptors, then committed (`vocabulary/uw-orb-k10-l4.bin`, trained by
//! `cargo run -p uw-slam --release --example train_vocabulary`) on images the crate may ship
//! under its licence: uw-sim renders and the SUBVO pool frames (MIT); `vocabulary/PROVENANCE.md`
//! gives the data and the command. An image becomes a sparse
//! tf-idf vector over the leaves (words), L1-normalised, and two images score
//! `1 - |v - w|_1 / 2` in [0, 1].
//!
//! No maintained Rust crate provides a binary (ORB) vocabulary tree: the DBoW ports on
//! crates.io are unmaintained or for float descriptors, hence this module.

use std::path::Path;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::SlamError;
use crate::features::{Descriptor, hamming};

/// The committed vocabulary, embedded so that no file is read at run time.
const DEFAULT_VOCABULARY: &[u8] = include_bytes!("../vocabulary/uw-orb-k10-l4.bin");
const MAGIC: &[u8; 8] = b"UWVOC01\n";

/// A vocabulary tree over 256-bit ORB descriptors.
#[derive(Debug, Clone, PartialEq)]
pub struct Vocabulary {
    branching: usize,
    levels: usize,
    /// Cluster centres in level order: level 1 (`k` nodes), level 2 (`k²`), ... The children
    /// of node `i` of level `l` are nodes `i k .. (i + 1) k` of level `l + 1`.
    centres: Vec<Descriptor>,
    /// Inverse document frequency of each leaf (word).
    idf: Vec<f32>,
}

/// A sparse, L1-normalised tf-idf vector: `(word, weight)` sorted by word.
pub type BowVector = Vec<(u32, f32)>;

impl Vocabulary {
    /// The committed vocabulary.
    pub fn embedded() -> Result<Self, SlamError> {
        Self::from_bytes(DEFAULT_VOCABULARY, Path::new("<embedded vocabulary>"))
    }

    /// Reads a vocabulary file written by [`Vocabulary::to_bytes`].
    pub fn load(path: &Path) -> Result<Self, SlamError> {
        let bytes = std::fs::read(path).map_err(|source| SlamError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, path)
    }

    /// Number of words (leaves).
    pub fn words(&self) -> usize {
        self.idf.len()
    }

    /// Trains a tree on `images` (each a set of descriptors): k-majority clustering level by
    /// level, then idf over the images.
    pub fn train(images: &[Vec<Descriptor>], branching: usize, levels: usize, seed: u64) -> Self {
        let branching = branching.max(2);
        let levels = levels.max(1);
        let all: Vec<Descriptor> = images.iter().flatten().copied().collect();
        let mut rng = StdRng::seed_from_u64(seed);
        let mut centres = Vec::new();
        // Clusters of the current level (descriptor indices), in level order.
        let mut clusters: Vec<Vec<usize>> = vec![(0..all.len()).collect()];
        for _ in 0..levels {
            let mut next = Vec::with_capacity(clusters.len() * branching);
            for members in &clusters {
                let (level_centres, groups) = k_majority(&all, members, branching, &mut rng);
                centres.extend(level_centres);
                next.extend(groups);
            }
            clusters = next;
        }
        let mut vocabulary = Self {
            branching,
            levels,
            centres,
            idf: Vec::new(),
        };
        let words = branching.pow(u32::try_from(levels).unwrap_or(u32::MAX));
        let mut document_frequency = vec![0u32; words];
        for image in images {
            let mut seen: Vec<u32> = image.iter().map(|d| vocabulary.word(d)).collect();
            seen.sort_unstable();
            seen.dedup();
            for w in seen {
                document_frequency[w as usize] += 1;
            }
        }
        let n = images.len().max(1) as f32;
        vocabulary.idf = document_frequency
            .iter()
            .map(|&df| if df == 0 { 0.0 } else { (n / df as f32).ln() })
            .collect();
        vocabulary
    }

    /// The leaf a descriptor falls in.
    pub fn word(&self, descriptor: &Descriptor) -> u32 {
        self.node(descriptor, self.levels)
    }

    /// The node a descriptor falls in at `level` (1 = the root's children; `levels` = the
    /// words), numbered within that level.
    pub fn node(&self, descriptor: &Descriptor, level: usize) -> u32 {
        let k = self.branching;
        let (mut level_start, mut level_len, mut node) = (0usize, k, 0usize);
        for _ in 0..level.clamp(1, self.levels) {
            let children = level_start + node * k..level_start + (node + 1) * k;
            let best = children
                .min_by_key(|&c| hamming(descriptor, &self.centres[c]))
                .unwrap_or(level_start);
            node = best - level_start;
            level_start += level_len;
            level_len *= k;
        }
        // Cast: fewer words than u32::MAX (checked on load).
        node as u32
    }

    /// The level whose nodes group descriptors for matching between two images (DBoW2's
    /// "direct index"): three above the words (10 groups for the embedded vocabulary). Two
    /// above (100 groups) lost a third of the loop matches on the lawn-mower run.
    pub fn grouping_level(&self) -> usize {
        self.levels.saturating_sub(3).max(1)
    }

    /// The image's tf-idf vector, L1-normalised.
    pub fn transform(&self, descriptors: &[Descriptor]) -> BowVector {
        let mut words: Vec<u32> = descriptors.iter().map(|d| self.word(d)).collect();
        words.sort_unstable();
        let mut bow: BowVector = Vec::new();
        for w in words {
            match bow.last_mut() {
                Some((last, weight)) if *last == w => *weight += 1.0,
                _ => bow.push((w, 1.0)),
            }
        }
        for (w, weight) in &mut bow {
            *weight *= self.idf[*w as usize];
        }
        bow.retain(|(_, weight)| *weight > 0.0);
        let total: f32 = bow.iter().map(|(_, weight)| weight).sum();
        if total > 0.0 {
            bow.iter_mut().for_each(|(_, weight)| *weight /= total);
        }
        bow
    }

    /// DBoW2's L1 score in [0, 1]: `1 - |a - b|_1 / 2` for L1-normalised vectors, i.e. the sum
    /// over shared words of `min`-like terms.
    pub fn score(a: &BowVector, b: &BowVector) -> f32 {
        let (mut i, mut j, mut sum) = (0, 0, 0.0f32);
        while i < a.len() && j < b.len() {
            match a[i].0.cmp(&b[j].0) {
                std::cmp::Ordering::Less => i += 1,
                std::cmp::Ordering::Greater => j += 1,
                std::cmp::Ordering::Equal => {
                    let (x, y) = (a[i].1, b[j].1);
                    sum += x.abs() + y.abs() - (x - y).abs();
                    i += 1;
                    j += 1;
                }
            }
        }
        sum / 2.0
    }

    /// The vocabulary as bytes, for [`Vocabulary::from_bytes`].
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        // Casts: small counts.
        out.extend((self.branching as u32).to_le_bytes());
        out.extend((self.levels as u32).to_le_bytes());
        for c in &self.centres {
            for word in c {
                out.extend(word.to_le_bytes());
            }
        }
        for w in &self.idf {
            out.extend(w.to_le_bytes());
        }
        out
    }

    /// A vocabulary from bytes written by [`Vocabulary::to_bytes`]; `path` names them in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, SlamError> {
        let bad = |reason: String| SlamError::Invalid {
            path: path.to_path_buf(),
            reason,
        };
        let rest = bytes
            .strip_prefix(MAGIC.as_slice())
            .ok_or_else(|| bad("not a uw-slam vocabulary (magic)".into()))?;
        let u32_at = |b: &[u8], at: usize| -> Result<u32, SlamError> {
            b.get(at..at + 4)
                .and_then(|s| s.try_into().ok())
                .map(u32::from_le_bytes)
                .ok_or_else(|| bad("truncated header".into()))
        };
        let (branching, levels) = (u32_at(rest, 0)? as usize, u32_at(rest, 4)? as usize);
        if !(2..=64).contains(&branching) || !(1..=8).contains(&levels) {
            return Err(bad(format!("branching {branching}, levels {levels}")));
        }
        let words = branching.pow(levels as u32);
        let nodes: usize = (1..=levels).map(|l| branching.pow(l as u32)).sum();
        if words >= u32::MAX as usize || rest.len() != 8 + nodes * 32 + words * 4 {
            return Err(bad(format!(
                "{} bytes for {nodes} centres and {words} words",
                rest.len()
            )));
        }
        let body = &rest[8..];
        let centres = body[..nodes * 32]
            .chunks_exact(32)
            .map(|c| {
                std::array::from_fn(|i| {
                    let mut word = [0u8; 8];
                    word.copy_from_slice(&c[i * 8..i * 8 + 8]);
                    u64::from_le_bytes(word)
                })
            })
            .collect();
        let idf = body[nodes * 32..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Ok(Self {
            branching,
            levels,
            centres,
            idf,
        })
    }
}

/// Splits `members` into `k` clusters: k-means++ seeding by Hamming distance, then Lloyd
/// iterations with bitwise-majority centres. Clusters with too few members repeat a centre so
/// that the tree stays complete.
fn k_majority(
    all: &[Descriptor],
    members: &[usize],
    k: usize,
    rng: &mut StdRng,
) -> (Vec<Descriptor>, Vec<Vec<usize>>) {
    if members.len() <= k {
        let mut centres: Vec<Descriptor> = members.iter().map(|&i| all[i]).collect();
        let mut groups: Vec<Vec<usize>> = members.iter().map(|&i| vec![i]).collect();
        let filler = centres.first().copied().unwrap_or([0; 4]);
        centres.resize(k, filler);
        groups.resize(k, Vec::new());
        return (centres, groups);
    }
    let mut centres = vec![all[members[rng.random_range(0..members.len())]]];
    let mut nearest: Vec<u32> = members
        .iter()
        .map(|&i| hamming(&all[i], &centres[0]))
        .collect();
    while centres.len() < k {
        let total: f64 = nearest.iter().map(|&d| f64::from(d * d)).sum();
        let pick = if total > 0.0 {
            let mut target = rng.random_range(0.0..total);
            nearest
                .iter()
                .position(|&d| {
                    target -= f64::from(d * d);
                    target <= 0.0
                })
                .unwrap_or(members.len() - 1)
        } else {
            rng.random_range(0..members.len())
        };
        let c = all[members[pick]];
        centres.push(c);
        for (d, &i) in nearest.iter_mut().zip(members) {
            *d = (*d).min(hamming(&all[i], &c));
        }
    }
    let mut groups = vec![Vec::new(); k];
    for _ in 0..8 {
        groups.iter_mut().for_each(Vec::clear);
        for &i in members {
            let best = (0..k)
                .min_by_key(|&c| hamming(&all[i], &centres[c]))
                .unwrap_or(0);
            groups[best].push(i);
        }
        for (centre, group) in centres.iter_mut().zip(&groups) {
            if group.is_empty() {
                continue;
            }
            let mut counts = [0u32; 256];
            for &i in group {
                for (bit, count) in counts.iter_mut().enumerate() {
                    *count += ((all[i][bit / 64] >> (bit % 64)) & 1) as u32;
                }
            }
            let n = group.len() as u32;
            *centre = std::array::from_fn(|w| {
                (0..64).fold(0u64, |acc, b| {
                    acc | (u64::from(2 * counts[w * 64 + b] > n) << b)
                })
            });
        }
    }
    (centres, groups)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_descriptors(rng: &mut StdRng, n: usize) -> Vec<Descriptor> {
        (0..n)
            .map(|_| std::array::from_fn(|_| rng.random()))
            .collect()
    }

    #[test]
    fn same_image_scores_one_and_round_trips() -> Result<(), SlamError> {
        let mut rng = StdRng::seed_from_u64(1);
        // Few descriptors per image against 64 words, so that words are rare and idf informs.
        let images: Vec<Vec<Descriptor>> =
            (0..20).map(|_| random_descriptors(&mut rng, 30)).collect();
        let voc = Vocabulary::train(&images, 4, 3, 7);
        assert_eq!(voc.words(), 64);
        let a = voc.transform(&images[0]);
        let b = voc.transform(&images[1]);
        let half: Vec<Descriptor> = images[0][..15]
            .iter()
            .chain(&images[1][..15])
            .copied()
            .collect();
        let h = voc.transform(&half);
        let (same, mixed, other) = (
            Vocabulary::score(&a, &a),
            Vocabulary::score(&a, &h),
            Vocabulary::score(&a, &b),
        );
        assert!((same - 1.0).abs() < 1e-5, "{same}");
        assert!(other < mixed && mixed < same, "{other} {mixed} {same}");
        let back = Vocabulary::from_bytes(&voc.to_bytes(), Path::new("mem"))?;
        assert_eq!(back, voc);
        assert!(Vocabulary::from_bytes(b"nonsense", Path::new("x")).is_err());
        Ok(())
    }

    #[test]
    fn embedded_vocabulary_loads() -> Result<(), SlamError> {
        let voc = Vocabulary::embedded()?;
        assert_eq!(voc.words(), 10_000);
        Ok(())
    }
}
