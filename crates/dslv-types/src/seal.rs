//! A checksum sealed onto the end of a whole-file format (the model files of dslv-svr and
//! `dslv svr fit`): the payload, then the 8 bytes `DSLVCRC1`, then the CRC-32 (IEEE) of
//! the payload as 4 big-endian bytes. A MessagePack reader of the payload stops before the
//! seal, so older readers still read sealed files; a file without a seal (written before
//! seals existed) is read as it is.

use std::path::Path;

use crate::error::TypesError;

/// The 8 bytes that open a seal.
pub const SEAL_MAGIC: &[u8; 8] = b"DSLVCRC1";
/// Length of a seal: magic and CRC-32.
const SEAL_LEN: usize = 12;

/// `payload` with its seal appended.
pub fn seal(mut payload: Vec<u8>) -> Vec<u8> {
    let crc = crc32fast::hash(&payload);
    payload.extend_from_slice(SEAL_MAGIC);
    payload.extend_from_slice(&crc.to_be_bytes());
    payload
}

/// The payload of a sealed file, checked against its seal; the whole of `bytes` when it
/// has no seal. `path` names the file in the error.
///
/// Errors: [`TypesError::ChecksumMismatch`] when the contents changed after sealing.
pub fn unseal<'a>(path: &Path, bytes: &'a [u8]) -> Result<&'a [u8], TypesError> {
    if bytes.len() < SEAL_LEN || &bytes[bytes.len() - SEAL_LEN..bytes.len() - 4] != SEAL_MAGIC {
        return Ok(bytes);
    }
    let (payload, tail) = bytes.split_at(bytes.len() - SEAL_LEN);
    let expected = u32::from_be_bytes([tail[8], tail[9], tail[10], tail[11]]);
    let actual = crc32fast::hash(payload);
    if actual != expected {
        return Err(TypesError::ChecksumMismatch {
            path: path.to_path_buf(),
            expected,
            actual,
        });
    }
    Ok(payload)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sealed_payload_unseals_to_itself() {
        let sealed = seal(b"model bytes".to_vec());
        assert_eq!(unseal(Path::new("m"), &sealed).unwrap(), b"model bytes");
    }

    #[test]
    fn a_changed_byte_is_a_checksum_error_and_an_unsealed_file_reads_as_is() {
        let mut sealed = seal(b"model bytes".to_vec());
        sealed[2] ^= 0x20;
        let e = unseal(Path::new("m.msgpack"), &sealed).unwrap_err();
        assert!(e.to_string().contains("m.msgpack"), "{e}");
        assert_eq!(unseal(Path::new("m"), b"old").unwrap(), b"old");
    }
}
