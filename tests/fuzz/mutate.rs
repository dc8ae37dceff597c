//! Mutations of valid seed files: byte flips, truncation, deletion, duplication, and
//! insertion of hostile tokens (non-finite and huge numbers, negative counts, NUL,
//! invalid UTF-8, very long lines, deep nesting), also in place of a number of the file.

use proptest::prelude::*;
use proptest::sample::Index;

/// Tokens that break parsers: numbers out of range or not finite, signs, separators,
/// NUL, a BOM, invalid UTF-8, nesting.
pub const HOSTILE: &[&[u8]] = &[
    b"nan", b"NaN", b"-nan", b"inf", b"-inf", b"infinity", b"1e309", b"-1e309", b"1e-320", b"-0", b"0", b"-1", b"-2",
    b"4294967296", b"4294967295", b"2147483648", b"-2147483649", b"65536", b"99999999999999999999",
    b"18446744073709551615", b"18446744073709551616", b"9223372036854775807", b"-9223372036854775808",
    b"1.7976931348623157e308", b"0x10", b"1_000", b"+1", b".", b"e", b"\0", b"\xef\xbb\xbf", b"\xff\xfe", b"\xc3",
    b"\xed\xa0\x80", b" ", b"\n", b"\r\n", b"\r", b"\t", b"#", b"[", b"]", b"{", b"}", b"(", b")", b"\"", b"'", b"=",
    b",", b":", b";", b"/", b"//", b"-", b"true", b"null", b"[]", b"{}", b"\"\"",
];

const LONG: &[&[u8]] = &[b"9", b"a", b"[", b"{", b"[[", b"a=[", b" ", b"1 ", b"/"];

/// Long tokens: a very long line, a very long number, deep nesting.
fn long_token() -> impl Strategy<Value = Vec<u8>> {
    (prop::sample::select(LONG), 1000usize..70_000)
        .prop_map(|(t, n)| t.repeat(n))
}

pub fn token() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        6 => prop::sample::select(HOSTILE).prop_map(<[u8]>::to_vec),
        2 => prop::collection::vec(any::<u8>(), 1..16),
        1 => long_token(),
    ]
}

#[derive(Clone, Debug)]
pub enum Mutation {
    Flip(Index, u8),
    Set(Index, u8),
    Truncate(Index),
    Delete(Index, u16),
    Duplicate(Index, u16),
    Insert(Index, Vec<u8>),
    /// Replaces the n-th number of the text (a run of digits, signs, dots and `e`).
    Number(Index, Vec<u8>),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        2 => (any::<Index>(), 0u8..8).prop_map(|(i, b)| Mutation::Flip(i, b)),
        1 => (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::Set(i, b)),
        1 => any::<Index>().prop_map(Mutation::Truncate),
        1 => (any::<Index>(), 1u16..64).prop_map(|(i, n)| Mutation::Delete(i, n)),
        1 => (any::<Index>(), 1u16..256).prop_map(|(i, n)| Mutation::Duplicate(i, n)),
        3 => (any::<Index>(), token()).prop_map(|(i, t)| Mutation::Insert(i, t)),
        4 => (any::<Index>(), token()).prop_map(|(i, t)| Mutation::Number(i, t)),
    ]
}

fn is_number_byte(b: u8) -> bool {
    b.is_ascii_digit() || matches!(b, b'-' | b'+' | b'.' | b'e' | b'E')
}

/// The byte ranges of the numbers of `bytes`.
fn numbers(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i].is_ascii_digit() {
            let mut a = i;
            while a > 0 && is_number_byte(bytes[a - 1]) {
                a -= 1;
            }
            let mut b = i;
            while b < bytes.len() && is_number_byte(bytes[b]) {
                b += 1;
            }
            out.push((a, b));
            i = b;
        } else {
            i += 1;
        }
    }
    out
}

impl Mutation {
    pub fn apply(&self, bytes: &mut Vec<u8>) {
        let at = |i: &Index, len: usize| if len == 0 { 0 } else { i.index(len) };
        match self {
            Mutation::Flip(i, bit) if !bytes.is_empty() => {
                let k = at(i, bytes.len());
                bytes[k] ^= 1 << bit;
            }
            Mutation::Set(i, b) if !bytes.is_empty() => {
                let k = at(i, bytes.len());
                bytes[k] = *b;
            }
            Mutation::Truncate(i) => bytes.truncate(at(i, bytes.len() + 1)),
            Mutation::Delete(i, n) => {
                let k = at(i, bytes.len());
                let end = (k + *n as usize).min(bytes.len());
                bytes.drain(k..end);
            }
            Mutation::Duplicate(i, n) => {
                let k = at(i, bytes.len());
                let end = (k + *n as usize).min(bytes.len());
                let chunk = bytes[k..end].to_vec();
                bytes.splice(k..k, chunk);
            }
            Mutation::Insert(i, t) => {
                let k = at(i, bytes.len() + 1);
                bytes.splice(k..k, t.iter().copied());
            }
            Mutation::Number(i, t) => {
                let found = numbers(bytes);
                if !found.is_empty() {
                    let (a, b) = found[i.index(found.len())];
                    bytes.splice(a..b, t.iter().copied());
                }
            }
            _ => {}
        }
    }
}

/// One of `seeds` with 1 to 8 mutations applied.
pub fn mutations(seeds: Vec<Vec<u8>>) -> impl Strategy<Value = Vec<u8>> {
    (prop::sample::select(seeds), prop::collection::vec(mutation(), 1..8)).prop_map(|(mut bytes, ms)| {
        for m in &ms {
            m.apply(&mut bytes);
        }
        bytes
    })
}

/// Mutations of `seeds` and structured near-valid files from `structured`, half each.
pub fn inputs(seeds: Vec<Vec<u8>>, structured: impl Strategy<Value = Vec<u8>>) -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![mutations(seeds), structured]
}

/// A number for a text format: ordinary values mixed with hostile ones.
pub fn number_text() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => (-10.0f64..10.0).prop_map(|v| format!("{v}")),
        2 => prop::sample::select(&[0.0f64, 1.0, -1.0, 0.5, 2.0][..]).prop_map(|v| format!("{v}")),
        2 => prop::sample::select(HOSTILE).prop_map(|t| String::from_utf8_lossy(t).into_owned()),
        1 => any::<i64>().prop_map(|v| v.to_string()),
    ]
}
