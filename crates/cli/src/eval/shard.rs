//! `--shard I/N`: which episodes of the requested range one process of a sharded evaluation
//! runs.
//!
//! Shard `I` of `N` takes the episodes at positions `k = I, I + N, I + 2N, …` of the range
//! `first..first + episodes` (0-based within the range, `k % N == I`): round-robin, so the
//! shards of a range differ in length by at most one episode. Every episode draws from its own
//! stream (seed, scenario, index), so a shard's episodes equal those of the unsharded run;
//! `edf merge-reports` ([`super::merge`]) joins the shards' reports into the one the unsharded
//! run writes.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// One shard of a split evaluation: `index` of `count`, `index < count`.
///
/// Written `I/N` on the command line and in `report.json` (`"shard": "0/4"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Shard {
    index: u64,
    count: u64,
}

impl Shard {
    /// The whole range (`0/1`): what an unsharded evaluation runs.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Shard `index` of `count`.
    ///
    /// # Errors
    /// `count == 0` or `index >= count`, saying what was expected.
    pub fn new(index: u64, count: u64) -> Result<Self, String> {
        if count == 0 {
            return Err(format!(
                "{index}/{count}: the shard count N must be at least 1 (expected I/N with \
                 0 <= I < N, e.g. 0/4)"
            ));
        }
        if index >= count {
            return Err(format!(
                "{index}/{count}: the shard index I must be below the count N = {count} \
                 (expected I/N with 0 <= I < N, so 0/{count} to {}/{count})",
                count - 1
            ));
        }
        Ok(Self { index, count })
    }

    /// `I`, in `0..count`.
    pub fn index(self) -> u64 {
        self.index
    }

    /// `N`, at least 1.
    pub fn count(self) -> u64 {
        self.count
    }

    /// The episode indices of this shard of the range `first..first + episodes`, in order.
    pub fn indices(self, first: u64, episodes: u64) -> impl Iterator<Item = u64> {
        (first..first.saturating_add(episodes))
            .skip(usize::try_from(self.index).unwrap_or(usize::MAX))
            .step_by(usize::try_from(self.count).unwrap_or(usize::MAX))
    }

    /// How many of `episodes` this shard holds.
    pub fn len(self, episodes: u64) -> u64 {
        episodes.saturating_sub(self.index).div_ceil(self.count)
    }

    /// Whether this shard holds no episode of a range of `episodes` (more shards than
    /// episodes).
    pub fn is_empty(self, episodes: u64) -> bool {
        self.len(episodes) == 0
    }

    /// Whether the episode `index` of the range starting at `first` is this shard's.
    pub fn holds(self, first: u64, index: u64) -> bool {
        index >= first && (index - first) % self.count == self.index
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let expected = "expected I/N with 0 <= I < N, e.g. 0/4";
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| format!("{s:?} has no `/` ({expected})"))?;
        let num = |what: &str, t: &str| {
            t.trim().parse::<u64>().map_err(|_| {
                format!("{s:?}: the {what} {t:?} is not a non-negative integer ({expected})")
            })
        };
        Shard::new(num("shard index I", i)?, num("shard count N", n)?)
    }
}

impl TryFrom<String> for Shard {
    type Error = String;

    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl From<Shard> for String {
    fn from(s: Shard) -> String {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_range_round_robin() {
        for (first, episodes) in [(0u64, 1u64), (5, 7), (10, 3), (0, 50)] {
            for count in 1..=9 {
                let mut all: Vec<u64> = Vec::new();
                for i in 0..count {
                    let s = Shard::new(i, count).unwrap();
                    let ix: Vec<u64> = s.indices(first, episodes).collect();
                    assert_eq!(ix.len() as u64, s.len(episodes), "{s} of {episodes}");
                    assert_eq!(s.is_empty(episodes), ix.is_empty());
                    for &k in &ix {
                        assert!(s.holds(first, k) && (k - first) % count == i, "{s}: {k}");
                        for j in (0..count).filter(|&j| j != i) {
                            assert!(!Shard::new(j, count).unwrap().holds(first, k));
                        }
                    }
                    all.extend(ix);
                }
                all.sort_unstable();
                assert_eq!(all, (first..first + episodes).collect::<Vec<_>>());
            }
        }
        let whole: Vec<u64> = Shard::WHOLE.indices(3, 4).collect();
        assert_eq!(whole, vec![3, 4, 5, 6]);
        let s: Vec<u64> = Shard::new(1, 3).unwrap().indices(10, 7).collect();
        assert_eq!(s, vec![11, 14]);
        assert!(!Shard::new(1, 3).unwrap().holds(10, 9));
        // The largest range is iterated lazily.
        let big = Shard::new(2, 4).unwrap();
        assert_eq!(big.len(1 << 32), 1 << 30);
        assert_eq!(big.indices(0, 1 << 32).nth(2), Some(10));
    }

    #[test]
    fn parse_and_print() {
        let s: Shard = "1/4".parse().unwrap();
        assert_eq!((s.index(), s.count()), (1, 4));
        assert_eq!(s.to_string(), "1/4");
        assert_eq!(" 0 / 1 ".trim().parse::<Shard>().unwrap(), Shard::WHOLE);
        let e = "3/2".parse::<Shard>().unwrap_err();
        assert!(e.contains("3/2") && e.contains("below the count") && e.contains("0/2 to 1/2"));
        let e = "0/0".parse::<Shard>().unwrap_err();
        assert!(e.contains("at least 1") && e.contains("0 <= I < N"), "{e}");
        let e = "2".parse::<Shard>().unwrap_err();
        assert!(e.contains("no `/`") && e.contains("I/N"), "{e}");
        let e = "a/2".parse::<Shard>().unwrap_err();
        assert!(e.contains("shard index I \"a\""), "{e}");
        let e = "1/-2".parse::<Shard>().unwrap_err();
        assert!(e.contains("shard count N \"-2\""), "{e}");
        // In report.json a shard is its text; a bad one is refused.
        assert_eq!(serde_json::to_string(&s).unwrap(), "\"1/4\"");
        assert_eq!(serde_json::from_str::<Shard>("\"1/4\"").unwrap(), s);
        let e = serde_json::from_str::<Shard>("\"4/4\"").unwrap_err();
        assert!(e.to_string().contains("below the count"), "{e}");
    }
}
