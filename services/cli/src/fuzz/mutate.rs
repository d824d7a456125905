//! The mutations: what a hostile or broken peer does to a well-formed input. Byte-level
//! (flips, overwrites with boundary bytes, insertions, deletions, repeats, truncation, splices
//! of another seed) and, because most of our inputs are text (JSON, TOML, YAML), token-level
//! (a number replaced by a boundary value: 2^63, -1, 1e308, ...; a delimiter inserted).
//!
//! Every input is a pure function of (run seed, input index): any input of a run can be made
//! again without the ones before it (`diverwatch fuzz --start`).

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Numbers that break arithmetic, allocation and indexing when they come from outside.
const NUMBERS: &[&str] = &[
    "0",
    "-0",
    "-1",
    "1",
    "255",
    "256",
    "65535",
    "65536",
    "4294967295",
    "4294967296",
    "2147483647",
    "-2147483648",
    "9223372036854775807",
    "-9223372036854775808",
    "9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    "1e308",
    "-1e308",
    "1e309",
    "5e-324",
    "1e-400",
    "0.1",
    "NaN",
    "Infinity",
    "\"\"",
    "null",
    "true",
    "[]",
    "{}",
];

/// Bytes at the edges: NUL, the top of ASCII, the sign bits, an invalid UTF-8 start.
const BYTES: &[u8] = &[0x00, 0x01, 0x7f, 0x80, 0xff, 0xfe, b'"', b'\\', b'\n', b'{', b'[', b'}', b']', b',', b':', b'=', b'#', b'/'];

/// The random source of input `index` of the run seeded `seed`.
pub fn rng_for(seed: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index);
    rng
}

/// Input `index`: one of `seeds`, mutated one to eight times. With no seeds, random bytes.
pub fn input(seeds: &[Vec<u8>], seed: u64, index: u64) -> Vec<u8> {
    let mut rng = rng_for(seed, index);
    if seeds.is_empty() {
        let mut v = vec![0; rng.random_range(0..256)];
        rng.fill_bytes(&mut v);
        return v;
    }
    let mut v = seeds[rng.random_range(0..seeds.len())].clone();
    // One input in a hundred is a seed as it is: the well-formed path stays exercised.
    if rng.random_ratio(1, 100) {
        return v;
    }
    for _ in 0..rng.random_range(1..=8) {
        mutate(&mut v, seeds, &mut rng);
    }
    v
}

/// One mutation of `v`.
pub fn mutate(v: &mut Vec<u8>, seeds: &[Vec<u8>], rng: &mut impl Rng) {
    if v.is_empty() {
        v.push(BYTES[rng.random_range(0..BYTES.len())]);
        return;
    }
    let at = rng.random_range(0..v.len());
    match rng.random_range(0..10) {
        0 => v[at] ^= 1 << rng.random_range(0..8),
        1 => v[at] = BYTES[rng.random_range(0..BYTES.len())],
        2 => v.insert(at, BYTES[rng.random_range(0..BYTES.len())]),
        3 => {
            let end = (at + rng.random_range(1..=16)).min(v.len());
            v.drain(at..end);
        }
        4 => {
            // A run repeated: lengths and nesting grow.
            let end = (at + rng.random_range(1..=32)).min(v.len());
            let run = v[at..end].to_vec();
            for _ in 0..rng.random_range(1..=8) {
                v.splice(at..at, run.iter().copied());
            }
        }
        5 => v.truncate(at),
        6 => {
            // A splice of another seed: fields of one message in another.
            let other = &seeds[rng.random_range(0..seeds.len())];
            if !other.is_empty() {
                let from = rng.random_range(0..other.len());
                let end = (from + rng.random_range(1..=64)).min(other.len());
                v.splice(at..at, other[from..end].iter().copied());
            }
        }
        7 => {
            // Four bytes of a length or count field set to all ones or a huge value.
            let word: [u8; 4] = if rng.random() { [0xff; 4] } else { [0x00, 0x00, 0x00, 0x80] };
            for (k, b) in word.iter().enumerate() {
                if let Some(x) = v.get_mut(at + k) {
                    *x = *b;
                }
            }
        }
        _ => replace_number(v, at, rng),
    }
}

/// The number (or, failing one, the byte) at or after `at` replaced by a boundary value.
fn replace_number(v: &mut Vec<u8>, at: usize, rng: &mut impl Rng) {
    let number = |b: u8| b.is_ascii_digit() || b == b'-' || b == b'.' || b == b'e' || b == b'E' || b == b'+';
    let replacement = NUMBERS[rng.random_range(0..NUMBERS.len())].as_bytes();
    match v[at..].iter().position(|&b| b.is_ascii_digit()) {
        Some(off) => {
            let mut start = at + off;
            while start > 0 && number(v[start - 1]) {
                start -= 1;
            }
            let mut end = at + off;
            while end < v.len() && number(v[end]) {
                end += 1;
            }
            v.splice(start..end, replacement.iter().copied());
        }
        None => {
            v.splice(at..at, replacement.iter().copied());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_input_is_the_same_for_the_same_seed_and_index_whatever_came_before() {
        let seeds = vec![br#"{"a": 12, "b": [1.5, -3]}"#.to_vec(), b"x = 1\n".to_vec()];
        let later = input(&seeds, 7, 1000);
        for i in 0..1000 {
            input(&seeds, 7, i);
        }
        assert_eq!(input(&seeds, 7, 1000), later);
        assert_ne!(input(&seeds, 8, 1000), later, "another run seed, another input");
    }

    #[test]
    fn mutations_change_inputs_and_reach_the_boundary_numbers() {
        let seeds = vec![br#"{"n": 50, "t": 1000000}"#.to_vec()];
        let inputs: Vec<Vec<u8>> = (0..2000).map(|i| input(&seeds, 1, i)).collect();
        let changed = inputs.iter().filter(|v| **v != seeds[0]).count();
        assert!(changed > 1900, "{changed} of 2000 inputs differ from the seed");
        assert!(inputs.iter().any(|v| v.windows(19).any(|w| w == b"9223372036854775807")), "no i64::MAX");
        assert!(inputs.iter().any(|v| v.is_empty() || v.len() < seeds[0].len() / 2), "no truncation");
    }
}
