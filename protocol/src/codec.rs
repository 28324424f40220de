//! CDR encoding and decoding of [`Message`]s.
//!
//! A payload is the 4-byte encapsulation header followed by the message as
//! plain (XCDR1) CDR, which is what ROS 2, DDS and Foxglove call `cdr`:
//!
//! ```text
//! byte 0..2  encapsulation identifier: 00 01 = CDR_LE (written), 00 00 = CDR_BE (also read)
//! byte 2..4  options: 00 00 (written; ignored when read)
//! byte 4..   body: fields in declaration order, each primitive aligned to its
//!            own size (8 for uint64/double) relative to byte 4, zero padding
//! ```

use byteorder::{BigEndian, ByteOrder, LittleEndian};

use crate::{DecodeError, Message, MAX_PAYLOAD_BYTES, PROTOCOL_VERSION};

/// Encapsulation identifier of plain CDR, big endian.
const CDR_BE: [u8; 2] = [0x00, 0x00];
/// Encapsulation identifier of plain CDR, little endian (what we write).
const CDR_LE: [u8; 2] = [0x00, 0x01];
/// Encapsulation options as written.
const OPTIONS: [u8; 2] = [0x00, 0x00];
/// Length of identifier plus options.
const ENCAPSULATION_LEN: usize = 4;
/// Writers may pad the body to a multiple of this many bytes (RTPS
/// serialized payloads are 4-byte aligned); such padding is tolerated.
const BODY_PADDING_ALIGNMENT: usize = 4;
/// Initial capacity of [`encode`]'s buffer; every message fits (the largest,
/// `LoopStatistics`, is 196 bytes).
const ENCODE_CAPACITY: usize = 196;

/// Encodes `msg` as a CDR_LE payload in a new buffer.
///
/// Does not [`validate`](Message::validate) the message.
pub fn encode<M: Message>(msg: &M) -> Vec<u8> {
    let mut buf = Vec::with_capacity(ENCODE_CAPACITY);
    encode_into(msg, &mut buf);
    buf
}

/// Clears `buf` and encodes `msg` into it as a CDR_LE payload.
///
/// A caller reusing one buffer does not allocate once its capacity suffices.
/// Does not [`validate`](Message::validate) the message.
pub fn encode_into<M: Message>(msg: &M, buf: &mut Vec<u8>) {
    buf.clear();
    buf.extend_from_slice(&CDR_LE);
    buf.extend_from_slice(&OPTIONS);
    // The serializer counts alignment from its first byte, i.e. from the
    // start of the body, as CDR requires.
    cdr_encoding::to_writer::<M, LittleEndian, _>(&mut *buf, msg)
        .expect("messages are fixed-size primitives and writing to a Vec cannot fail");
}

/// Decodes and validates a payload.
///
/// Checks, in this order, each failing with its [`DecodeError`]: length at
/// most [`MAX_PAYLOAD_BYTES`] (`Oversized`), at least the encapsulation
/// header (`Truncated`), encapsulation CDR_LE or CDR_BE (`Encapsulation`),
/// `header.protocol_version` (`WrongVersion`; read first, as every message
/// starts with it), the CDR body (`Truncated` if short, `Malformed`
/// otherwise), nothing after the body but up to 3 bytes padding it to a
/// multiple of 4 (`TrailingBytes`), enum values (`InvalidEnum`), and finally
/// [`Message::validate`] (`NonFinite`, `OutOfRange`). Never panics.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    let len = bytes.len();
    if len > MAX_PAYLOAD_BYTES {
        return Err(DecodeError::Oversized {
            len,
            max: MAX_PAYLOAD_BYTES,
        });
    }
    let Some((encapsulation, body)) = bytes.split_first_chunk::<ENCAPSULATION_LEN>() else {
        return Err(DecodeError::Truncated { len });
    };
    match [encapsulation[0], encapsulation[1]] {
        CDR_LE => decode_body::<M, LittleEndian>(body, len),
        CDR_BE => decode_body::<M, BigEndian>(body, len),
        found => Err(DecodeError::Encapsulation { found }),
    }
}

/// Decodes the body after the encapsulation header; `len` is the payload length.
fn decode_body<M: Message, BO: ByteOrder>(body: &[u8], len: usize) -> Result<M, DecodeError> {
    let Some(version) = body.first_chunk::<2>() else {
        return Err(DecodeError::Truncated { len });
    };
    let found = BO::read_u16(version);
    if found != PROTOCOL_VERSION {
        return Err(DecodeError::WrongVersion {
            found,
            expected: PROTOCOL_VERSION,
        });
    }
    let (repr, consumed) =
        cdr_encoding::from_bytes::<M::Repr, BO>(body).map_err(|err| match err {
            cdr_encoding::Error::Eof => DecodeError::Truncated { len },
            other => DecodeError::Malformed(other.to_string()),
        })?;
    let extra = body.len().saturating_sub(consumed);
    if extra > padding_after(consumed) {
        return Err(DecodeError::TrailingBytes { extra });
    }
    let msg = M::from_repr(repr)?;
    msg.validate()?;
    Ok(msg)
}

/// Bytes needed after a body of `body_len` bytes to reach a multiple of
/// [`BODY_PADDING_ALIGNMENT`].
fn padding_after(body_len: usize) -> usize {
    (BODY_PADDING_ALIGNMENT - body_len % BODY_PADDING_ALIGNMENT) % BODY_PADDING_ALIGNMENT
}
