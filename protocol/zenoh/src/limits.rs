//! The bounds every session puts on what it receives.

/// The largest message a session accepts (`transport/link/rx/max_message_size`), bytes:
/// placeholder until the bound is derived.
pub const MAX_MESSAGE_SIZE_BYTES: usize = 1_048_576;
