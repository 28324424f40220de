//! What a test's `[bed]` and a service's share: the bed's id in the key expressions
//! (`ptb/v1/<id>/...`) and how long a lock-step bed may take to answer a step, with their rules.

/// How long a lock-step bed may take to answer a step unless configured, ms.
pub const DEFAULT_TIMEOUT_MS: u64 = 2000;

use ptb_protocol::keys::BedIdError;

/// A `[bed]` field that breaks its rule ([`check_id`], [`check_timeout_ms`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BedError {
    /// `bed.id` is not a valid bed id in the key expressions.
    #[error("bed.id: {0}")]
    Id(#[source] BedIdError),
    /// `bed.timeout_ms` is outside 1-60000.
    #[error("bed.timeout_ms = {0} must be in 1-60000")]
    TimeoutMs(u64),
}

/// Checks `bed.id`; the error names the field and the rule.
pub fn check_id(id: &str) -> Result<(), BedError> {
    ptb_protocol::keys::validate_bed_id(id).map_err(BedError::Id)
}

/// Checks `bed.timeout_ms`; the error names the field and the rule.
pub fn check_timeout_ms(timeout_ms: u64) -> Result<(), BedError> {
    if (1..=60_000).contains(&timeout_ms) {
        Ok(())
    } else {
        Err(BedError::TimeoutMs(timeout_ms))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_id_and_timeout_name_their_field() {
        assert!(matches!(
            check_id("a/b"),
            Err(BedError::Id(BedIdError::Character { position: 1, .. }))
        ));
        assert_eq!(check_timeout_ms(0), Err(BedError::TimeoutMs(0)));
        assert_eq!(check_timeout_ms(2000), Ok(()));
    }
}
