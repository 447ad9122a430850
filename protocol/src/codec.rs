//! The one codec: every byte encoding of scq (messages sent as bytes, policy files) goes
//! through here, so that replacing bincode is a one-file change.

use serde::{Deserialize, Serialize};

/// An encoding or decoding failure.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// Could not encode.
    #[error("cannot encode {what}: {source}")]
    Encode {
        /// What was being encoded.
        what: &'static str,
        /// Cause.
        source: bincode::error::EncodeError,
    },
    /// Could not decode (truncated, corrupt, or of another format).
    #[error("cannot decode {what}: {source}")]
    Decode {
        /// What was being decoded.
        what: &'static str,
        /// Cause.
        source: bincode::error::DecodeError,
    },
    /// Nothing to decode (a frame without a message).
    #[error("cannot decode {what}: it is empty")]
    Empty {
        /// What was being decoded.
        what: &'static str,
    },
    /// Decoded, but bytes were left over.
    #[error("cannot decode {what}: {extra} trailing bytes")]
    Trailing {
        /// What was being decoded.
        what: &'static str,
        /// How many bytes were left.
        extra: usize,
    },
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_little_endian().with_fixed_int_encoding()
}

/// Encodes a value.
pub fn encode<T: Serialize>(value: &T, what: &'static str) -> Result<Vec<u8>, CodecError> {
    bincode::serde::encode_to_vec(value, config()).map_err(|source| CodecError::Encode { what, source })
}

/// Encodes a value into `out` (cleared first; its capacity is reused).
pub fn encode_into<T: Serialize>(value: &T, out: &mut Vec<u8>, what: &'static str) -> Result<(), CodecError> {
    out.clear();
    bincode::serde::encode_into_std_write(value, out, config())
        .map_err(|source| CodecError::Encode { what, source })?;
    Ok(())
}

/// Encodes a value after what `out` already holds (a frame header, say).
pub fn encode_append<T: Serialize>(value: &T, out: &mut Vec<u8>, what: &'static str) -> Result<(), CodecError> {
    bincode::serde::encode_into_std_write(value, out, config())
        .map_err(|source| CodecError::Encode { what, source })?;
    Ok(())
}

/// Decodes a value that must fill `bytes` exactly. Byte blocks are read in place (the owned
/// decoder would copy each into a fresh `Vec` first).
pub fn decode<'de, T: Deserialize<'de>>(bytes: &'de [u8], what: &'static str) -> Result<T, CodecError> {
    let (v, used) = bincode::serde::borrow_decode_from_slice(bytes, config())
        .map_err(|source| CodecError::Decode { what, source })?;
    if used != bytes.len() {
        return Err(CodecError::Trailing { what, extra: bytes.len() - used });
    }
    Ok(v)
}

/// Decodes a frame: one or more values encoded one after another (how a transport sends several
/// messages to one peer at once), appended to `into` in order. On an error the values decoded
/// before it stay in `into`, for the caller to recycle.
pub fn decode_frame<'de, T: Deserialize<'de>>(
    mut frame: &'de [u8],
    what: &'static str,
    into: &mut std::collections::VecDeque<T>,
) -> Result<(), CodecError> {
    if frame.is_empty() {
        return Err(CodecError::Empty { what });
    }
    while !frame.is_empty() {
        let (v, used) = bincode::serde::borrow_decode_from_slice(frame, config())
            .map_err(|source| CodecError::Decode { what, source })?;
        into.push_back(v);
        frame = &frame[used..];
    }
    Ok(())
}

/// A kind of file scq writes and reads back: every such file is a fixed header — magic,
/// format version, the CRC-32 of the configuration it belongs to, the payload's length and the
/// payload's CRC-32 — followed by the payload. [`open`] checks all of it before a byte of the
/// payload is decoded, so a file of another kind, a truncated file or one flipped byte is
/// refused with a reason instead of being decoded into garbage (or a huge allocation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FileKind {
    /// The first eight bytes of every file of this kind.
    pub magic: [u8; 8],
    /// The format version this build writes and reads.
    pub version: u32,
    /// What to call it in errors ("policy file").
    pub name: &'static str,
}

/// Bytes before the payload of a sealed file.
pub const SEALED_HEADER_LEN: usize = 8 + 4 + 4 + 8 + 4;

/// Why a sealed file was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FileError {
    /// Shorter than the header.
    #[error("not a complete {name}: {len} bytes, shorter than the {SEALED_HEADER_LEN}-byte header")]
    TooShort {
        /// The kind expected.
        name: &'static str,
        /// The file's length.
        len: usize,
    },
    /// The magic is not this kind's.
    #[error("not an scq {name}: it starts with {found:?}, not {expected:?}")]
    OtherKind {
        /// The kind expected.
        name: &'static str,
        /// The first bytes found (printable characters only).
        found: String,
        /// The magic expected.
        expected: String,
    },
    /// Another format version.
    #[error("{name} format version {found} is not supported (this build reads version {supported})")]
    Version {
        /// The kind.
        name: &'static str,
        /// The file's version.
        found: u32,
        /// This build's.
        supported: u32,
    },
    /// The payload is shorter or longer than the header says.
    #[error("{name} is truncated or has trailing bytes: the header announces {announced} payload bytes, {present} are present")]
    Length {
        /// The kind.
        name: &'static str,
        /// Payload length in the header.
        announced: u64,
        /// Bytes after the header.
        present: usize,
    },
    /// The payload's checksum does not match.
    #[error("{name} is corrupt: payload checksum {computed:08x} does not match the recorded {recorded:08x}")]
    Checksum {
        /// The kind.
        name: &'static str,
        /// Recorded in the header.
        recorded: u32,
        /// Computed over the payload.
        computed: u32,
    },
}

/// A sealed file's payload after its header checked out.
#[derive(Debug, Clone, Copy)]
pub struct Sealed<'a> {
    /// The CRC-32 of the configuration recorded in the header (see [`config_crc`]).
    pub config_crc: u32,
    /// The payload bytes.
    pub payload: &'a [u8],
}

/// The CRC-32 that identifies a configuration (of its canonical JSON text).
pub fn config_crc(config_json: &str) -> u32 {
    crc32fast::hash(config_json.as_bytes())
}

/// A file of `kind`: the header, then `payload`.
pub fn seal(kind: &FileKind, config_crc: u32, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(SEALED_HEADER_LEN + payload.len());
    out.extend_from_slice(&kind.magic);
    out.extend_from_slice(&kind.version.to_le_bytes());
    out.extend_from_slice(&config_crc.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// Checks a file of `kind` (magic, version, length, checksum) and returns its payload.
pub fn open<'a>(kind: &FileKind, bytes: &'a [u8]) -> Result<Sealed<'a>, FileError> {
    let name = kind.name;
    if bytes.len() < SEALED_HEADER_LEN {
        if !bytes.is_empty() && !bytes.starts_with(&kind.magic[..bytes.len().min(8)]) {
            return Err(other_kind(kind, bytes));
        }
        return Err(FileError::TooShort { name, len: bytes.len() });
    }
    if bytes[..8] != kind.magic {
        return Err(other_kind(kind, bytes));
    }
    let word = |at: usize| u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
    let version = word(8);
    if version != kind.version {
        return Err(FileError::Version { name, found: version, supported: kind.version });
    }
    let config_crc = word(12);
    let mut len = [0u8; 8];
    len.copy_from_slice(&bytes[16..24]);
    let announced = u64::from_le_bytes(len);
    let payload = &bytes[SEALED_HEADER_LEN..];
    if announced != payload.len() as u64 {
        return Err(FileError::Length { name, announced, present: payload.len() });
    }
    let recorded = word(24);
    let computed = crc32fast::hash(payload);
    if recorded != computed {
        return Err(FileError::Checksum { name, recorded, computed });
    }
    Ok(Sealed { config_crc, payload })
}

fn other_kind(kind: &FileKind, bytes: &[u8]) -> FileError {
    let printable = |b: &[u8]| -> String {
        b.iter().map(|&c| if c.is_ascii_graphic() || c == b' ' { c as char } else { '.' }).collect()
    };
    FileError::OtherKind {
        name: kind.name,
        found: printable(&bytes[..bytes.len().min(8)]),
        expected: printable(&kind.magic),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_truncation() {
        let v: (u64, Vec<f64>, String) = (7, vec![1.5, -2.0], "x".into());
        let b = encode(&v, "test").unwrap();
        let back: (u64, Vec<f64>, String) = decode(&b, "test").unwrap();
        assert_eq!(back, v);
        assert!(decode::<(u64, Vec<f64>, String)>(&b[..b.len() - 3], "test").is_err());
    }

    const KIND: FileKind = FileKind { magic: *b"SCQTEST\0", version: 3, name: "test file" };

    #[test]
    fn a_sealed_file_opens_and_every_damage_is_named() {
        let file = seal(&KIND, 77, b"payload bytes");
        let s = open(&KIND, &file).unwrap();
        assert_eq!((s.config_crc, s.payload), (77, &b"payload bytes"[..]));
        // Every truncation.
        for n in 0..file.len() {
            let e = open(&KIND, &file[..n]).unwrap_err();
            assert!(matches!(e, FileError::TooShort { .. } | FileError::Length { .. }), "{n}: {e}");
        }
        // Every single flipped bit.
        for byte in 0..file.len() {
            for bit in 0..8 {
                let mut bad = file.clone();
                bad[byte] ^= 1 << bit;
                if (12..16).contains(&byte) {
                    // The configuration's CRC is the caller's to compare.
                    assert_ne!(open(&KIND, &bad).unwrap().config_crc, 77);
                } else {
                    assert!(open(&KIND, &bad).is_err(), "flipped bit {bit} of byte {byte} went unnoticed");
                }
            }
        }
        let mut long = file.clone();
        long.push(0);
        assert!(matches!(open(&KIND, &long), Err(FileError::Length { .. })));
        let e = open(&KIND, b"run,episode,capture_time\n0,0,12.5\n").unwrap_err();
        assert!(e.to_string().contains("not an scq test file"), "{e}");
        let mut v2 = file.clone();
        v2[8] = 4;
        assert!(open(&KIND, &v2).unwrap_err().to_string().contains("version 4"));
    }
}
