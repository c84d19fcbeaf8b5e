//! A tag family: its codes, where each bit lies in the tag, and how a code read from an
//! image is told apart from the others (the nearest code in Hamming distance, in any of
//! the four rotations).

use super::tag36h11;

/// The families the detector reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FamilyKind {
    Tag36h11,
}

impl FamilyKind {
    /// `36h11` (or `tag36h11`).
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "36h11" | "tag36h11" => Some(FamilyKind::Tag36h11),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            FamilyKind::Tag36h11 => "36h11",
        }
    }
}

/// A family, ready to decode.
#[derive(Debug, Clone)]
pub struct Family {
    pub kind: FamilyKind,
    codes: &'static [u64],
    /// The 36 bits' modules `(column, row)` in the 8 x 8 grid whose outer ring is the black
    /// border.
    pub(crate) bits: Vec<(u8, u8)>,
    /// Modules across, border included.
    pub(crate) grid: u8,
    /// Bit `i` of a code goes to bit `rotate[i]` when the tag turns 90 degrees clockwise.
    rotate: Vec<u8>,
    /// Fewest bits any two codes differ in, in any rotation.
    pub min_distance: u32,
}

/// A code, recognised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Match {
    pub id: u32,
    /// Bits that differed from the family's code.
    pub hamming: u32,
    /// Quarter turns clockwise that bring the code read to the family's.
    pub rotation: u8,
}

impl Family {
    pub fn new(kind: FamilyKind) -> Self {
        let (codes, bit_x, bit_y, min_distance) = match kind {
            FamilyKind::Tag36h11 => (&tag36h11::CODES[..], &tag36h11::BIT_X, &tag36h11::BIT_Y, 11),
        };
        let bits: Vec<(u8, u8)> = bit_x.iter().copied().zip(bit_y.iter().copied()).collect();
        let grid = 8u8;
        let rotate = bits
            .iter()
            .map(|&(x, y)| {
                // Turning the tag clockwise takes module (x, y) to (grid - 1 - y, x).
                let to = (grid - 1 - y, x);
                bits.iter()
                    .position(|&b| b == to)
                    .expect("the bits are closed under rotation") as u8
            })
            .collect();
        Self {
            kind,
            codes,
            bits,
            grid,
            rotate,
            min_distance,
        }
    }

    pub fn len(&self) -> usize {
        self.codes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.codes.is_empty()
    }

    /// The code of tag `id`.
    pub fn code(&self, id: u32) -> Option<u64> {
        self.codes.get(id as usize).copied()
    }

    fn nbits(&self) -> usize {
        self.bits.len()
    }

    /// `code` as it reads once the tag has turned a quarter clockwise.
    pub fn rotate_code(&self, code: u64) -> u64 {
        let n = self.nbits();
        let mut out = 0u64;
        for i in 0..n {
            if code >> (n - 1 - i) & 1 == 1 {
                out |= 1 << (n - 1 - self.rotate[i] as usize);
            }
        }
        out
    }

    /// The family's code nearest `read` in any rotation, if within `max_hamming` bits.
    pub fn decode(&self, read: u64, max_hamming: u32) -> Option<Match> {
        let mut best: Option<Match> = None;
        let mut code = read;
        for rotation in 0..4u8 {
            for (id, c) in self.codes.iter().enumerate() {
                let hamming = (code ^ c).count_ones();
                if hamming <= max_hamming && best.is_none_or(|b| hamming < b.hamming) {
                    best = Some(Match {
                        id: id as u32,
                        hamming,
                        rotation,
                    });
                }
            }
            code = self.rotate_code(code);
        }
        best
    }

    /// Whether module `(column, row)` of tag `id`'s grid (border included, the white ring
    /// around it at -1 and `grid`) is white.
    pub fn is_white(&self, id: u32, column: i32, row: i32) -> bool {
        let g = i32::from(self.grid);
        if column < 0 || row < 0 || column >= g || row >= g {
            return true;
        }
        if column == 0 || row == 0 || column == g - 1 || row == g - 1 {
            return false;
        }
        let code = self.code(id).unwrap_or(0);
        let n = self.nbits();
        self.bits
            .iter()
            .position(|&(x, y)| i32::from(x) == column && i32::from(y) == row)
            .is_some_and(|i| code >> (n - 1 - i) & 1 == 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_code_is_found_in_every_rotation_and_with_up_to_two_bits_wrong() {
        let f = Family::new(FamilyKind::Tag36h11);
        assert_eq!(f.len(), 587);
        for id in [0u32, 1, 7, 100, 586] {
            let mut code = f.code(id).unwrap();
            for turns in 0..4u8 {
                let m = f.decode(code, 0).unwrap();
                assert_eq!((m.id, m.hamming), (id, 0));
                assert_eq!((m.rotation + turns) % 4, 0, "id {id}, {turns} turns");
                let damaged = code ^ (1 << 3) ^ (1 << 30);
                assert_eq!(
                    f.decode(damaged, 2).map(|m| (m.id, m.hamming)),
                    Some((id, 2))
                );
                assert!(f.decode(damaged, 1).is_none());
                code = f.rotate_code(code);
            }
            assert_eq!(code, f.code(id).unwrap(), "four turns are none");
        }
    }

    #[test]
    fn the_codes_are_as_far_apart_as_the_family_says() {
        let f = Family::new(FamilyKind::Tag36h11);
        let rotations: Vec<[u64; 4]> = (0..f.len() as u32)
            .map(|id| {
                let c = f.code(id).unwrap();
                let r1 = f.rotate_code(c);
                let r2 = f.rotate_code(r1);
                [c, r1, r2, f.rotate_code(r2)]
            })
            .collect();
        let mut nearest = u32::MAX;
        for (i, a) in rotations.iter().enumerate() {
            for r in &a[1..] {
                nearest = nearest.min((a[0] ^ r).count_ones());
            }
            for b in &rotations[i + 1..] {
                for r in b {
                    nearest = nearest.min((a[0] ^ r).count_ones());
                }
            }
        }
        assert_eq!(nearest, f.min_distance);
    }

    #[test]
    fn the_border_is_black_and_the_ring_around_it_white() {
        let f = Family::new(FamilyKind::Tag36h11);
        for i in -1..9 {
            assert!(f.is_white(0, i, -1) && f.is_white(0, -1, i) && f.is_white(0, 8, i));
        }
        for i in 0..8 {
            assert!(!f.is_white(0, i, 0) && !f.is_white(0, 0, i) && !f.is_white(0, 7, i));
        }
        // Tag 0's first bit (module (1, 1)) is its code's most significant.
        let first = f.code(0).unwrap() >> 35 & 1 == 1;
        assert_eq!(f.is_white(0, 1, 1), first);
    }
}
