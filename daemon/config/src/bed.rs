//! What a test's `[bed]` and a service's share: the bed's id in the key expressions
//! (`ptb/v1/<id>/...`) and how long a lock-step bed may take to answer a step, with their rules.

/// How long a lock-step bed may take to answer a step unless configured, ms.
pub const DEFAULT_TIMEOUT_MS: u64 = 2000;

/// Checks `bed.id`; the error names the field and the rule.
pub fn check_id(id: &str) -> Result<(), String> {
    ptb_protocol::keys::validate_bed_id(id).map_err(|e| format!("bed.id: {e}"))
}

/// Checks `bed.timeout_ms`; the error names the field and the rule.
pub fn check_timeout_ms(timeout_ms: u64) -> Result<(), String> {
    if (1..=60_000).contains(&timeout_ms) {
        Ok(())
    } else {
        Err(format!("bed.timeout_ms = {timeout_ms} must be in 1-60000"))
    }
}
