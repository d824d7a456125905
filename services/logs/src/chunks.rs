//! Answers over Zenoh in parts: a recording can be larger than one Zenoh message may be (and
//! than the memory of a robot's computer), so the queryable reads it as it sends it, in
//! numbered chunks, and the asker writes each one where it belongs as it arrives.
//!
//! Each reply is `offset` (u64, little-endian), `total` (u64, little-endian), then the bytes
//! at `offset` of an answer `total` bytes long. The asker accepts only the chunk that starts
//! where the previous one ended and refuses an answer that stops short of its total, so a lost,
//! repeated or reordered reply is an error, never a silently damaged file.

use crate::{LogsError, Result};
use std::io::{Read, Write};

/// Bytes of answer per reply.
pub const CHUNK_BYTES: usize = 256 * 1024;
/// Bytes of each reply before its data.
pub const CHUNK_HEADER: usize = 16;

/// The replies carrying the `total` bytes read from `src`, `chunk` bytes each (the last one
/// shorter); an empty answer is one reply with no data. A source that ends before `total`
/// bytes ends the replies with an error.
pub fn chunks<R: Read>(mut src: R, total: u64, chunk: usize) -> impl Iterator<Item = std::io::Result<Vec<u8>>> {
    let chunk = chunk.max(1);
    let mut offset = 0u64;
    let mut done = false;
    std::iter::from_fn(move || {
        if done {
            return None;
        }
        let n = usize::try_from(total - offset).map_or(chunk, |left| left.min(chunk));
        let mut reply = Vec::with_capacity(CHUNK_HEADER + n);
        reply.extend_from_slice(&offset.to_le_bytes());
        reply.extend_from_slice(&total.to_le_bytes());
        reply.resize(CHUNK_HEADER + n, 0);
        if let Err(e) = src.read_exact(&mut reply[CHUNK_HEADER..]) {
            done = true;
            return Some(Err(std::io::Error::new(e.kind(), format!("the answer ended before byte {} of {total}: {e}", offset + n as u64))));
        }
        offset += n as u64;
        done = offset >= total;
        Some(Ok(reply))
    })
}

/// An answer put back together from its [`chunks`], written to `out` as they arrive.
pub struct Reassembly<W: Write> {
    out: W,
    next: u64,
    total: Option<u64>,
}

impl<W: Write> Reassembly<W> {
    pub fn new(out: W) -> Self {
        Reassembly { out, next: 0, total: None }
    }

    /// Bytes received so far.
    pub fn received(&self) -> u64 {
        self.next
    }

    /// True once every byte of the answer has arrived.
    pub fn is_complete(&self) -> bool {
        self.total == Some(self.next)
    }

    /// Takes one reply: refused unless it is the chunk that starts where the last one ended,
    /// of the same answer, within its length.
    pub fn accept(&mut self, reply: &[u8]) -> Result<()> {
        let bad = |what: String| Err(LogsError::Transfer(what));
        if reply.len() < CHUNK_HEADER {
            return bad(format!("a reply of {} bytes has no chunk header ({CHUNK_HEADER} bytes)", reply.len()));
        }
        let word = |at: usize| u64::from_le_bytes(std::array::from_fn(|i| reply[at + i]));
        let (offset, total, data) = (word(0), word(8), &reply[CHUNK_HEADER..]);
        if let Some(t) = self.total
            && t != total
        {
            return bad(format!("a reply says the answer is {total} bytes long, an earlier one said {t}"));
        }
        if self.total.is_some() && self.is_complete() {
            return bad(format!("a reply came after the whole answer ({total} bytes)"));
        }
        if offset != self.next {
            return bad(format!("a reply holds bytes from {offset} where {} was next (a reply was lost, repeated or reordered)", self.next));
        }
        let end = offset.checked_add(data.len() as u64).filter(|&e| e <= total);
        let Some(end) = end else { return bad(format!("a reply holds {} bytes from {offset}, past the answer's {total}", data.len())) };
        self.out.write_all(data).map_err(|e| LogsError::Transfer(format!("writing the answer: {e}")))?;
        self.total = Some(total);
        self.next = end;
        Ok(())
    }

    /// The output, once the answer is complete; else what is missing.
    pub fn finish(mut self) -> Result<W> {
        match self.total {
            Some(t) if t == self.next => {
                self.out.flush().map_err(|e| LogsError::Transfer(format!("writing the answer: {e}")))?;
                Ok(self.out)
            }
            Some(t) => Err(LogsError::Transfer(format!("the answer stopped at {} of {t} bytes", self.next))),
            None => Err(LogsError::Transfer("no part of the answer arrived".into())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reassemble(replies: &[Vec<u8>]) -> Result<Vec<u8>> {
        let mut r = Reassembly::new(Vec::new());
        for reply in replies {
            r.accept(reply)?;
        }
        r.finish()
    }

    #[test]
    fn an_answer_goes_out_in_chunks_and_comes_back_whole() {
        let data: Vec<u8> = (0..10_000u32).map(|i| (i * 7 % 251) as u8).collect();
        for chunk in [1, 999, 1000, 10_000, 20_000] {
            let replies: Vec<Vec<u8>> = chunks(&data[..], data.len() as u64, chunk).collect::<std::io::Result<_>>().unwrap();
            assert_eq!(replies.len(), data.len().div_ceil(chunk), "chunk {chunk}");
            assert_eq!(reassemble(&replies).unwrap(), data, "chunk {chunk}");
        }
        let empty: Vec<Vec<u8>> = chunks(&[][..], 0, 100).collect::<std::io::Result<_>>().unwrap();
        assert_eq!(empty.len(), 1);
        assert_eq!(reassemble(&empty).unwrap(), Vec::<u8>::new());
    }

    #[test]
    fn a_lost_repeated_reordered_or_foreign_reply_is_refused() {
        let data = vec![5u8; 3000];
        let r: Vec<Vec<u8>> = chunks(&data[..], 3000, 1000).collect::<std::io::Result<_>>().unwrap();
        let err = |replies: &[Vec<u8>]| reassemble(replies).unwrap_err().to_string();
        assert!(err(&[r[0].clone(), r[2].clone()]).contains("from 2000 where 1000 was next"), "lost");
        assert!(err(&[r[0].clone(), r[0].clone()]).contains("from 0 where 1000 was next"), "repeated");
        assert!(err(&[r[1].clone(), r[0].clone()]).contains("from 1000 where 0 was next"), "reordered");
        assert!(err(&[r[0].clone(), r[1].clone()]).contains("stopped at 2000 of 3000"), "short");
        assert!(err(&[r[0].clone(), r[1].clone(), r[2].clone(), r[2].clone()]).contains("after the whole answer"), "extra");
        assert!(err(&[]).contains("no part"), "none");
        assert!(err(&[vec![1, 2, 3]]).contains("no chunk header"), "headless");
        let mut other = r[1].clone();
        other[8..16].copy_from_slice(&4000u64.to_le_bytes());
        assert!(err(&[r[0].clone(), other]).contains("4000 bytes long, an earlier one said 3000"), "two answers");
        let mut long = r[0].clone();
        long[8..16].copy_from_slice(&500u64.to_le_bytes());
        assert!(err(&[long]).contains("past the answer's 500"), "past the end");
    }

    #[test]
    fn a_source_shorter_than_its_total_ends_in_an_error() {
        let data = vec![1u8; 1500];
        let replies: Vec<std::io::Result<Vec<u8>>> = chunks(&data[..], 2500, 1000).collect();
        assert_eq!(replies.len(), 2);
        let e = replies[1].as_ref().unwrap_err().to_string();
        assert!(e.contains("before byte 2000 of 2500"), "{e}");
    }
}
