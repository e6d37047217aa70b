//! Irreducible representations of O(3) and their direct sums, as e3nn writes them.
//!
//! An [`Irrep`] is a degree `l` and a parity `p = ±1` (`"2e"`, `"1o"`). An [`Irreps`] is an
//! ordered list of blocks `mul × irrep` (`"64x0e+32x1e+16x2e"`). A feature vector with irreps
//! `I` has `I.dim()` entries: the blocks are concatenated in order, and each block is laid out
//! **mul-major**, exactly as in e3nn:
//!
//! ```text
//! index = block_offset + u·(2l+1) + (m+l),   u ∈ [0, mul),  m ∈ [-l, l]
//! ```
//!
//! Parsing is strict and typed: `"4x1q".parse::<Irreps>()` fails with an [`IrrepsParseError`]
//! that names the bad token and its byte position.
//!
//! ```
//! use edf_equivariant::irreps::{Irrep, Irreps};
//! let irreps: Irreps = "64x0e + 32x1e+16x2e".parse().unwrap();
//! assert_eq!(irreps.dim(), 64 + 32 * 3 + 16 * 5);
//! assert_eq!(irreps.to_string(), "64x0e+32x1e+16x2e");
//! assert_eq!(irreps.offsets(), vec![0, 64, 160]);
//! let out = Irreps::tensor_product(&"1x1o".parse().unwrap(), &"1x1o".parse().unwrap());
//! assert_eq!(out.to_string(), "1x0e+1x1e+1x2e");
//! assert!(Irrep::new(1, -1).product(Irrep::new(1, -1)).any(|ir| ir == Irrep::new(1, 1)));
//! ```

use std::fmt;
use std::ops::Range;
use std::str::FromStr;

/// An irreducible representation of O(3): degree `l` and parity `p ∈ {+1, -1}`.
///
/// Ordering follows e3nn (`Irrep` is a tuple `(l, p)` there): by `l`, then `p`, so
/// `0o < 0e < 1o < 1e`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Irrep {
    l: u32,
    p: i8,
}

impl Irrep {
    /// The irrep of degree `l` and parity `p`.
    ///
    /// # Panics
    /// If `p` is not `1` or `-1` (use [`Irrep::try_new`] for a fallible version).
    pub fn new(l: u32, p: i32) -> Self {
        Self::try_new(l, p)
            .unwrap_or_else(|| panic!("Irrep::new: parity must be +1 or -1, got {p}"))
    }

    /// The irrep of degree `l` and parity `p`, or `None` when `p ∉ {+1, -1}`.
    pub fn try_new(l: u32, p: i32) -> Option<Self> {
        match p {
            1 => Some(Self { l, p: 1 }),
            -1 => Some(Self { l, p: -1 }),
            _ => None,
        }
    }

    /// The irrep of the spherical harmonics of degree `l`: parity `(-1)^l` (e3nn's `"ly"`).
    pub fn spherical_harmonic(l: u32) -> Self {
        Self {
            l,
            p: if l.is_multiple_of(2) { 1 } else { -1 },
        }
    }

    /// The scalar irrep `0e`.
    pub const SCALAR: Irrep = Irrep { l: 0, p: 1 };

    /// Degree `l`.
    pub fn l(self) -> u32 {
        self.l
    }

    /// Parity, `+1` (even, `e`) or `-1` (odd, `o`).
    pub fn p(self) -> i32 {
        i32::from(self.p)
    }

    /// Dimension `2l + 1`.
    pub fn dim(self) -> usize {
        2 * self.l as usize + 1
    }

    /// Whether this is `0e`.
    pub fn is_scalar(self) -> bool {
        self == Self::SCALAR
    }

    /// The irreps in the product `self ⊗ other`: `l ∈ [|l1 - l2|, l1 + l2]` with parity
    /// `p1·p2`, in increasing `l` (e3nn's `Irrep.__mul__`).
    pub fn product(self, other: Irrep) -> impl Iterator<Item = Irrep> {
        let p = self.p * other.p;
        (self.l.abs_diff(other.l)..=self.l + other.l).map(move |l| Irrep { l, p })
    }

    /// Whether `out` appears in `self ⊗ other` (triangle rule and parity).
    pub fn couples_to(self, other: Irrep, out: Irrep) -> bool {
        self.l.abs_diff(other.l) <= out.l && out.l <= self.l + other.l && out.p == self.p * other.p
    }
}

impl fmt::Display for Irrep {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}{}", self.l, if self.p == 1 { 'e' } else { 'o' })
    }
}

impl FromStr for Irrep {
    type Err = IrrepsParseError;

    /// Parses `"2e"`, `"1o"` or `"3y"` (`y`: the parity `(-1)^l` of the harmonics).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        parse_irrep(s.trim(), s, 0)
    }
}

/// `mul` copies of one irrep: one block of an [`Irreps`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct MulIrrep {
    /// Multiplicity (number of channels).
    pub mul: usize,
    /// The irrep.
    pub ir: Irrep,
}

impl MulIrrep {
    /// `mul` copies of `ir`.
    pub fn new(mul: usize, ir: Irrep) -> Self {
        Self { mul, ir }
    }

    /// Dimension `mul · (2l + 1)`.
    pub fn dim(self) -> usize {
        self.mul * self.ir.dim()
    }
}

impl fmt::Display for MulIrrep {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}", self.mul, self.ir)
    }
}

/// Why an irreps string did not parse. Positions are byte offsets into the whole string.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IrrepsParseError {
    /// A `+`-separated term is empty (`"1x0e++2x1o"`, a leading or trailing `+`).
    #[error("irreps string {input:?}: empty term at byte {position}")]
    EmptyTerm {
        /// The whole string.
        input: String,
        /// Byte offset of the empty term.
        position: usize,
    },
    /// The multiplicity before `x` is not a non-negative integer.
    #[error(
        "irreps string {input:?}: bad multiplicity {token:?} at byte {position} (expected a non-negative integer)"
    )]
    BadMultiplicity {
        /// The whole string.
        input: String,
        /// The offending token.
        token: String,
        /// Byte offset of the token.
        position: usize,
    },
    /// The degree is not a non-negative integer.
    #[error(
        "irreps string {input:?}: bad degree {token:?} at byte {position} (expected a non-negative integer)"
    )]
    BadDegree {
        /// The whole string.
        input: String,
        /// The offending token.
        token: String,
        /// Byte offset of the token.
        position: usize,
    },
    /// The parity letter is missing or not one of `e`, `o`, `y`.
    #[error(
        "irreps string {input:?}: bad parity in {token:?} at byte {position} (expected a trailing 'e', 'o' or 'y')"
    )]
    BadParity {
        /// The whole string.
        input: String,
        /// The offending token.
        token: String,
        /// Byte offset of the token.
        position: usize,
    },
}

fn parse_irrep(token: &str, input: &str, position: usize) -> Result<Irrep, IrrepsParseError> {
    let bad_parity = || IrrepsParseError::BadParity {
        input: input.to_owned(),
        token: token.to_owned(),
        position,
    };
    let last = token.chars().last().ok_or_else(bad_parity)?;
    let digits = &token[..token.len() - last.len_utf8()];
    if last.is_ascii_digit() {
        return Err(bad_parity());
    }
    let l: u32 = if !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()) {
        digits.parse().map_err(|_| IrrepsParseError::BadDegree {
            input: input.to_owned(),
            token: digits.to_owned(),
            position,
        })?
    } else {
        return Err(IrrepsParseError::BadDegree {
            input: input.to_owned(),
            token: digits.to_owned(),
            position,
        });
    };
    match last {
        'e' => Ok(Irrep { l, p: 1 }),
        'o' => Ok(Irrep { l, p: -1 }),
        'y' => Ok(Irrep::spherical_harmonic(l)),
        _ => Err(bad_parity()),
    }
}

/// A direct sum of irreps: an ordered list of [`MulIrrep`] blocks (e3nn's `o3.Irreps`).
///
/// The order of the blocks is significant (it is the feature layout); blocks with `mul = 0`
/// are kept until [`Irreps::simplify`].
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash)]
pub struct Irreps {
    blocks: Vec<MulIrrep>,
}

/// The result of [`Irreps::sort`]: the sorted irreps and the permutation that produced them.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SortedIrreps {
    /// The sorted irreps.
    pub irreps: Irreps,
    /// `p[i]` is the new position of old block `i` (e3nn's `p`).
    pub p: Vec<usize>,
    /// `inv[j]` is the old position of new block `j` (e3nn's `inv`).
    pub inv: Vec<usize>,
}

impl Irreps {
    /// The empty direct sum (dimension 0).
    pub fn empty() -> Self {
        Self::default()
    }

    /// Irreps from a list of blocks, in order.
    pub fn new(blocks: Vec<MulIrrep>) -> Self {
        Self { blocks }
    }

    /// Irreps from `(mul, irrep)` pairs, in order.
    pub fn from_pairs(pairs: impl IntoIterator<Item = (usize, Irrep)>) -> Self {
        Self {
            blocks: pairs
                .into_iter()
                .map(|(mul, ir)| MulIrrep { mul, ir })
                .collect(),
        }
    }

    /// The irreps of spherical harmonics `0e + 1o + 2e + … + lmax` (one copy of each).
    pub fn spherical_harmonics(lmax: u32) -> Self {
        Self::from_pairs((0..=lmax).map(|l| (1, Irrep::spherical_harmonic(l))))
    }

    /// The blocks, in layout order.
    pub fn blocks(&self) -> &[MulIrrep] {
        &self.blocks
    }

    /// Number of blocks.
    pub fn len(&self) -> usize {
        self.blocks.len()
    }

    /// Whether there are no blocks.
    pub fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }

    /// Iterates over the blocks.
    pub fn iter(&self) -> std::slice::Iter<'_, MulIrrep> {
        self.blocks.iter()
    }

    /// Total dimension `Σ mul·(2l+1)`.
    pub fn dim(&self) -> usize {
        self.blocks.iter().map(|b| b.dim()).sum()
    }

    /// Total multiplicity `Σ mul`.
    pub fn num_irreps(&self) -> usize {
        self.blocks.iter().map(|b| b.mul).sum()
    }

    /// Largest degree, or `None` when empty.
    pub fn lmax(&self) -> Option<u32> {
        self.blocks.iter().map(|b| b.ir.l).max()
    }

    /// The offset of each block in the feature vector.
    pub fn offsets(&self) -> Vec<usize> {
        let mut off = 0;
        self.blocks
            .iter()
            .map(|b| {
                let o = off;
                off += b.dim();
                o
            })
            .collect()
    }

    /// The index range of each block in the feature vector (e3nn's `slices()`).
    pub fn slices(&self) -> Vec<Range<usize>> {
        let mut off = 0;
        self.blocks
            .iter()
            .map(|b| {
                let r = off..off + b.dim();
                off += b.dim();
                r
            })
            .collect()
    }

    /// Multiplicity of `ir` summed over all blocks (e3nn's `count`).
    pub fn count(&self, ir: Irrep) -> usize {
        self.blocks
            .iter()
            .filter(|b| b.ir == ir)
            .map(|b| b.mul)
            .sum()
    }

    /// Whether some block (with any multiplicity, even 0) carries `ir`.
    pub fn contains(&self, ir: Irrep) -> bool {
        self.blocks.iter().any(|b| b.ir == ir)
    }

    /// Merges *consecutive* blocks of the same irrep and drops blocks with `mul = 0`
    /// (e3nn's `simplify`; non-adjacent equal irreps stay separate, as in e3nn).
    pub fn simplify(&self) -> Irreps {
        let mut out: Vec<MulIrrep> = Vec::new();
        for b in &self.blocks {
            match out.last_mut() {
                Some(last) if last.ir == b.ir => last.mul += b.mul,
                _ if b.mul > 0 => out.push(*b),
                _ => {}
            }
        }
        Irreps { blocks: out }
    }

    /// Stable sort of the blocks by irrep in e3nn's order (`(l, p)`, so `0o` before `0e`),
    /// with the permutation (e3nn's `Irreps.sort`).
    pub fn sort(&self) -> SortedIrreps {
        self.sort_by_key(|ir| (ir.l, ir.p))
    }

    /// Stable sort with even parity first within each degree (`0e, 0o, 1e, 1o, …`): the
    /// order Equiformer's `sort_irreps_even_first` uses.
    pub fn sort_even_first(&self) -> SortedIrreps {
        self.sort_by_key(|ir| (ir.l, -ir.p))
    }

    fn sort_by_key<K: Ord>(&self, key: impl Fn(Irrep) -> K) -> SortedIrreps {
        let mut inv: Vec<usize> = (0..self.blocks.len()).collect();
        inv.sort_by_key(|&i| (key(self.blocks[i].ir), i));
        let mut p = vec![0; inv.len()];
        for (new, &old) in inv.iter().enumerate() {
            p[old] = new;
        }
        let irreps = Irreps {
            blocks: inv.iter().map(|&i| self.blocks[i]).collect(),
        };
        SortedIrreps { irreps, p, inv }
    }

    /// Concatenation `self + other` (the blocks of `self`, then those of `other`).
    pub fn concat(&self, other: &Irreps) -> Irreps {
        Irreps {
            blocks: self.blocks.iter().chain(&other.blocks).copied().collect(),
        }
    }

    /// The output irreps of the full tensor product `a ⊗ b` computed without data: for every
    /// pair of blocks, every `ir ∈ ir1 ⊗ ir2` with multiplicity `mul1·mul2`, then sorted and
    /// simplified (e3nn's `FullTensorProduct.irreps_out`).
    pub fn tensor_product(a: &Irreps, b: &Irreps) -> Irreps {
        let mut blocks = Vec::new();
        for x in &a.blocks {
            for y in &b.blocks {
                for ir in x.ir.product(y.ir) {
                    blocks.push(MulIrrep {
                        mul: x.mul * y.mul,
                        ir,
                    });
                }
            }
        }
        Irreps { blocks }.sort().irreps.simplify()
    }

    /// Drops blocks with `mul = 0` (e3nn's `remove_zero_multiplicities`).
    pub fn remove_zero_multiplicities(&self) -> Irreps {
        Irreps {
            blocks: self.blocks.iter().filter(|b| b.mul > 0).copied().collect(),
        }
    }

    /// The degree of every block, in order (e3nn's `ls` lists one entry per copy; this lists
    /// one per block).
    pub fn block_ls(&self) -> Vec<u32> {
        self.blocks.iter().map(|b| b.ir.l).collect()
    }
}

impl<'a> IntoIterator for &'a Irreps {
    type Item = &'a MulIrrep;
    type IntoIter = std::slice::Iter<'a, MulIrrep>;
    fn into_iter(self) -> Self::IntoIter {
        self.blocks.iter()
    }
}

impl From<Irrep> for Irreps {
    fn from(ir: Irrep) -> Self {
        Irreps {
            blocks: vec![MulIrrep { mul: 1, ir }],
        }
    }
}

impl fmt::Display for Irreps {
    /// e3nn's notation with an explicit multiplicity on every block: `"4x0e+2x1o"`;
    /// the empty irreps print as `""`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, b) in self.blocks.iter().enumerate() {
            if i > 0 {
                f.write_str("+")?;
            }
            write!(f, "{b}")?;
        }
        Ok(())
    }
}

impl FromStr for Irreps {
    type Err = IrrepsParseError;

    /// Parses e3nn strings: `+`-separated terms `[MULx]L(e|o|y)`, spaces allowed around terms;
    /// the empty (or all-blank) string is the empty irreps.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.trim().is_empty() {
            return Ok(Irreps::empty());
        }
        let mut blocks = Vec::new();
        let mut start = 0;
        for term in s.split('+') {
            let lead = term.len() - term.trim_start().len();
            let token = term.trim();
            let position = start + lead;
            start += term.len() + 1;
            if token.is_empty() {
                return Err(IrrepsParseError::EmptyTerm {
                    input: s.to_owned(),
                    position,
                });
            }
            let (mul, ir_tok, ir_pos) = match token.split_once('x') {
                Some((m, rest)) => {
                    let mul = if !m.is_empty() && m.bytes().all(|b| b.is_ascii_digit()) {
                        m.parse::<usize>().ok()
                    } else {
                        None
                    };
                    let mul = mul.ok_or_else(|| IrrepsParseError::BadMultiplicity {
                        input: s.to_owned(),
                        token: m.to_owned(),
                        position,
                    })?;
                    (mul, rest, position + m.len() + 1)
                }
                None => (1, token, position),
            };
            let ir = parse_irrep(ir_tok, s, ir_pos)?;
            blocks.push(MulIrrep { mul, ir });
        }
        Ok(Irreps { blocks })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_display_round_trip() {
        for s in [
            "64x0e+32x1e+16x2e",
            "1x0e",
            "0x1o+3x4e",
            "",
            "2x0o+1x0e+5x3o",
        ] {
            let ir: Irreps = s.parse().unwrap();
            assert_eq!(ir.to_string(), s);
            assert_eq!(ir.to_string().parse::<Irreps>().unwrap(), ir);
        }
        let ir: Irreps = " 0e + 2x1o +1y ".parse().unwrap();
        assert_eq!(ir.to_string(), "1x0e+2x1o+1x1o");
    }

    #[test]
    fn parse_errors_point_at_token() {
        let e = "4x0e+3x1q".parse::<Irreps>().unwrap_err();
        assert_eq!(
            e,
            IrrepsParseError::BadParity {
                input: "4x0e+3x1q".into(),
                token: "1q".into(),
                position: 7
            }
        );
        let e = "4x0e+ax1o".parse::<Irreps>().unwrap_err();
        assert!(
            matches!(e, IrrepsParseError::BadMultiplicity { position: 5, .. }),
            "{e:?}"
        );
        let e = "4x0e++1o".parse::<Irreps>().unwrap_err();
        assert!(
            matches!(e, IrrepsParseError::EmptyTerm { position: 5, .. }),
            "{e:?}"
        );
        let e = "4xe".parse::<Irreps>().unwrap_err();
        assert!(
            matches!(e, IrrepsParseError::BadDegree { position: 2, .. }),
            "{e:?}"
        );
        let e = "4x12".parse::<Irreps>().unwrap_err();
        assert!(
            matches!(e, IrrepsParseError::BadParity { position: 2, .. }),
            "{e:?}"
        );
        assert!(e.to_string().contains("byte 2"));
    }

    #[test]
    fn dims_offsets_simplify_sort() {
        let ir: Irreps = "4x0e+4x1o+2x2e+3x0e".parse().unwrap();
        assert_eq!(ir.dim(), 29);
        assert_eq!(ir.offsets(), vec![0, 4, 16, 26]);
        assert_eq!(ir.slices()[2], 16..26);
        assert_eq!(ir.count(Irrep::SCALAR), 7);
        let s = "1x1e+2x1e+0x2e+1x0e+1x0e"
            .parse::<Irreps>()
            .unwrap()
            .simplify();
        assert_eq!(s.to_string(), "3x1e+2x0e");
        let sorted = "1x1o+2x0e+3x0o+4x1e".parse::<Irreps>().unwrap().sort();
        assert_eq!(sorted.irreps.to_string(), "3x0o+2x0e+1x1o+4x1e");
        assert_eq!(sorted.inv, vec![2, 1, 0, 3]);
        assert_eq!(sorted.p, vec![2, 1, 0, 3]);
        let even = "1x1o+2x0e+3x0o+4x1e"
            .parse::<Irreps>()
            .unwrap()
            .sort_even_first();
        assert_eq!(even.irreps.to_string(), "2x0e+3x0o+4x1e+1x1o");
    }

    #[test]
    fn tensor_product_irreps() {
        let a: Irreps = "2x0e+1x1o".parse().unwrap();
        let b: Irreps = "1x1o+1x2e".parse().unwrap();
        assert_eq!(
            Irreps::tensor_product(&a, &b).to_string(),
            "1x0e+3x1o+1x1e+1x2o+3x2e+1x3o"
        );
    }
}
