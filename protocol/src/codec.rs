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
}
