//! A bounds check of a bag's records before the `mcap` crate parses them.
//!
//! `mcap` 0.26 allocates what a record declares before reading it: a string's or schema's
//! `u32` length, a chunk's `uncompressed_size`. A corrupt or hostile bag (found by this
//! project's fuzz test: 1.6 GB for an 8 kB file) would take gigabytes. This walk reads only the
//! length fields, refuses any that reach past their record, and decompresses each chunk
//! (streaming, so no more is allocated than the chunk really holds, at most
//! [`MAX_CHUNK_BYTES`]) to check the records inside it the same way, and that none reaches
//! past its chunk. A cut record (a killed recorder) ends the walk: the reader gets the bag up
//! to the last whole record, and reports the cut.

use std::io::Read;

/// The largest chunk read, uncompressed. Recorders write chunks of about 1 MiB (rosbag2's
/// default is 768 KiB, uw-ros writes 1 MiB); a bag with bigger ones is refused by name.
pub const MAX_CHUNK_BYTES: u64 = 64 << 20;

const CHUNK: u8 = 0x06;

/// The fields of one record, read front to back.
struct Fields<'a> {
    body: &'a [u8],
}

impl Fields<'_> {
    fn skip(&mut self, n: usize) -> Result<(), String> {
        if n > self.body.len() {
            return Err(format!("{n} bytes declared, {} left", self.body.len()));
        }
        self.body = &self.body[n..];
        Ok(())
    }

    fn u32(&mut self) -> Result<usize, String> {
        let bytes: [u8; 4] = self.take(4)?.try_into().map_err(|_| "short u32")?;
        Ok(u32::from_le_bytes(bytes) as usize)
    }

    fn u64(&mut self) -> Result<u64, String> {
        let bytes: [u8; 8] = self.take(8)?.try_into().map_err(|_| "short u64")?;
        Ok(u64::from_le_bytes(bytes))
    }

    fn take(&mut self, n: usize) -> Result<&[u8], String> {
        let body = self.body;
        self.skip(n)?;
        Ok(&body[..n])
    }

    /// A `u32`-prefixed string or byte array.
    fn prefixed(&mut self) -> Result<&[u8], String> {
        let n = self.u32()?;
        self.take(n)
    }
}

/// A chunk's header, then the records inside it.
fn check_chunk(body: &[u8]) -> Result<(), String> {
    let mut f = Fields { body };
    f.skip(16)?;
    let uncompressed = f.u64()?;
    if uncompressed > MAX_CHUNK_BYTES {
        return Err(format!(
            "a chunk of {uncompressed} bytes is over the {MAX_CHUNK_BYTES} read"
        ));
    }
    f.skip(4)?;
    let compression = f.prefixed()?.to_vec();
    let length = usize::try_from(f.u64()?).map_err(|e| e.to_string())?;
    let records = f.take(length)?;
    let inner = match compression.as_slice() {
        b"" => records.to_vec(),
        b"zstd" => {
            let mut out = Vec::new();
            zstd::stream::read::Decoder::new(records)
                .and_then(|d| d.take(uncompressed + 1).read_to_end(&mut out))
                .map_err(|e| format!("zstd chunk: {e}"))?;
            out
        }
        other => {
            return Err(format!(
                "chunk compression {:?} is not read (zstd or none)",
                String::from_utf8_lossy(other)
            ));
        }
    };
    if inner.len() as u64 != uncompressed {
        return Err(format!(
            "a chunk declares {uncompressed} bytes and holds {}",
            inner.len()
        ));
    }
    check_records(&inner, true).map(|_| ())
}

/// The length fields of one record (`opcode`, `body`) fit inside it; a chunk's records too.
fn check_record(opcode: u8, body: &[u8]) -> Result<(), String> {
    let mut f = Fields { body };
    match opcode {
        // Header: profile, library.
        0x01 => {
            f.prefixed()?;
            f.prefixed()?;
        }
        // Schema: id, name, encoding, data.
        0x03 => {
            f.skip(2)?;
            f.prefixed()?;
            f.prefixed()?;
            f.prefixed()?;
        }
        // Channel: id, schema id, topic, encoding, metadata (a map read entry by entry).
        0x04 => {
            f.skip(4)?;
            f.prefixed()?;
            f.prefixed()?;
            f.prefixed()?;
        }
        CHUNK => check_chunk(body)?,
        // Attachment: times, name, media type, data (u64-prefixed), crc.
        0x09 => {
            f.skip(16)?;
            f.prefixed()?;
            f.prefixed()?;
            let n = usize::try_from(f.u64()?).map_err(|e| e.to_string())?;
            f.skip(n)?;
        }
        // Attachment index: five u64, name, media type.
        0x0A => {
            f.skip(40)?;
            f.prefixed()?;
            f.prefixed()?;
        }
        // Metadata: name, map.
        0x0C => {
            f.prefixed()?;
        }
        // Metadata index: offset, length, name.
        0x0D => {
            f.skip(16)?;
            f.prefixed()?;
        }
        // Chunk index: the compression string after the offsets map.
        0x08 => {
            f.skip(32)?;
            f.prefixed()?;
            f.skip(8)?;
            f.prefixed()?;
        }
        // Messages, indexes, statistics, footer, data end: nothing allocated by declaration.
        _ => {}
    }
    Ok(())
}

/// Walks `records` (opcode, u64 length, body) and returns where the last whole one ends. In
/// the file a cut record ends the walk (a killed recorder); `in_chunk`, a record reaching past
/// the chunk is an error.
fn check_records(records: &[u8], in_chunk: bool) -> Result<usize, String> {
    let mut at = 0;
    while at < records.len() {
        let opcode = records[at];
        let mut f = Fields {
            body: &records[at + 1..],
        };
        match f.u64().ok().and_then(|l| usize::try_from(l).ok()) {
            Some(l) if l <= f.body.len() => {
                check_record(opcode, &f.body[..l])
                    .map_err(|e| format!("record 0x{opcode:02x}: {e}"))?;
                at += 9 + l;
            }
            _ if in_chunk => {
                return Err(format!(
                    "record 0x{opcode:02x} reaches past the end of its chunk"
                ));
            }
            _ => break,
        }
    }
    Ok(at)
}

/// Checks a whole bag (magic already checked) and returns its length up to the end of its last
/// whole record: all of it when it ends in the closing magic, less when it was cut. The reader
/// is handed only that part, so it never starts on a cut record.
pub fn check(bag: &[u8]) -> Result<usize, String> {
    let start = mcap::MAGIC.len().min(bag.len());
    let end = start + check_records(&bag[start..], false)?;
    Ok(if &bag[end..] == mcap::MAGIC {
        bag.len()
    } else {
        end
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![opcode];
        r.extend_from_slice(&(body.len() as u64).to_le_bytes());
        r.extend_from_slice(body);
        r
    }

    #[test]
    fn a_string_longer_than_its_record_is_refused() {
        // A schema whose name claims 1.6 GB.
        let mut body = vec![1, 0];
        body.extend_from_slice(&1_668_205_818u32.to_le_bytes());
        body.extend_from_slice(b"sensor_msgs/msg/Image");
        let e = check_records(&record(0x03, &body), false)
            .err()
            .unwrap_or_default();
        assert!(
            e.contains("record 0x03: 1668205818 bytes declared, 21 left"),
            "{e}"
        );
    }

    #[test]
    fn a_chunk_is_checked_inside_and_its_size_believed_only_when_true() {
        let inner = record(0x01, &[0, 0, 0, 0, 0, 0, 0, 0]);
        let chunk = |declared: u64, records: &[u8]| {
            let mut body = vec![0; 16];
            body.extend_from_slice(&declared.to_le_bytes());
            body.extend_from_slice(&[0; 4]);
            body.extend_from_slice(&0u32.to_le_bytes());
            body.extend_from_slice(&(records.len() as u64).to_le_bytes());
            body.extend_from_slice(records);
            record(CHUNK, &body)
        };
        assert!(check_records(&chunk(inner.len() as u64, &inner), false).is_ok());
        let e = check_records(&chunk(1 << 40, &inner), false)
            .err()
            .unwrap_or_default();
        assert!(e.contains("over the"), "{e}");
        let e = check_records(&chunk(3, &inner), false)
            .err()
            .unwrap_or_default();
        assert!(e.contains("declares 3 bytes and holds 17"), "{e}");
        let bad = record(0x01, &[9, 0, 0, 0]);
        assert!(check_records(&chunk(bad.len() as u64, &bad), false).is_err());
    }

    #[test]
    fn a_cut_record_ends_the_walk_quietly() {
        let mut bytes = record(0x01, &[0; 8]);
        let whole = bytes.len();
        bytes.extend_from_slice(&[0x03, 0xff, 0xff, 0, 0, 0, 0, 0, 0, 1, 2]);
        assert_eq!(check_records(&bytes, false), Ok(whole));
        // Inside a chunk the same cut is an error.
        assert!(check_records(&bytes, true).is_err());
    }
}
