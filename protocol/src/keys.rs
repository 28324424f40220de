//! Key expressions, versioned and parameterised by bed id.
//!
//! Every key is `ptb/v1/<bed_id>/<suffix>`. The bed id is one chunk of
//! ASCII letters, digits, `_` and `-`, so a key never contains wildcards or
//! extra `/` chunks.

use crate::Message;

/// First chunks of every key; the `v1` is [`PROTOCOL_VERSION`](crate::PROTOCOL_VERSION).
pub const PREFIX: &str = "ptb/v1";

/// Longest accepted bed id, in characters.
const MAX_BED_ID_LEN: usize = 64;

/// The key message `M` is published on for bed `bed_id`, e.g.
/// `key::<DynoSetpoint>("bed1") == "ptb/v1/bed1/dyno/setpoint"`.
///
/// Does not check `bed_id`; check it once with [`validate_bed_id`].
pub fn key<M: Message>(bed_id: &str) -> String {
    format!("{PREFIX}/{bed_id}/{}", M::KEY_SUFFIX)
}

/// The liveliness token the bed declares while it is up:
/// `ptb/v1/<bed_id>/alive/bed`. Its loss makes the daemon safe-stop.
pub fn bed_liveliness(bed_id: &str) -> String {
    format!("{PREFIX}/{bed_id}/alive/bed")
}

/// The liveliness token the lab's safety gateway declares while it is up (required by
/// `ptbd serve` with `[safety] require_gateway = true`): `ptb/v1/<bed_id>/alive/safety`.
pub fn safety_liveliness(bed_id: &str) -> String {
    format!("{PREFIX}/{bed_id}/alive/safety")
}

/// The liveliness token the daemon declares while it is up:
/// `ptb/v1/<bed_id>/alive/daemon`. Its loss makes the bed ramp the dyno to
/// a stop.
pub fn daemon_liveliness(bed_id: &str) -> String {
    format!("{PREFIX}/{bed_id}/alive/daemon")
}

/// Where daemons claim bed `bed_id` before they declare [`daemon_liveliness`]:
/// `ptb/v1/<bed_id>/claim/daemon`; each claim is a liveliness token below it, named by the
/// claiming session (`ptb/v1/<bed_id>/claim/daemon/<zid>`), so that of two daemons claiming at
/// once exactly one wins (docs/protocol.md, section 3).
pub fn daemon_claims(bed_id: &str) -> String {
    format!("{PREFIX}/{bed_id}/claim/daemon")
}

/// The daemon's control queryable (`ptbd serve`): `ptb/v1/<bed_id>/daemon/control`; JSON
/// queries and replies (docs/protocol.md, section 8).
pub fn daemon_control(bed_id: &str) -> String {
    format!("{PREFIX}/{bed_id}/daemon/control")
}

/// The daemon's status queryable (`ptbd serve`): `ptb/v1/<bed_id>/daemon/status`.
pub fn daemon_status(bed_id: &str) -> String {
    format!("{PREFIX}/{bed_id}/daemon/status")
}

/// The bed's preconditioning queryable, `ptb/v1/<bed_id>/precondition`: JSON
/// [`PreconditionCommand`](crate::precondition::PreconditionCommand) queries, carried out at
/// standstill (docs/protocol.md, section 10).
pub fn bed_precondition(bed_id: &str) -> String {
    format!("{PREFIX}/{bed_id}/precondition")
}

/// The software E-stop of a bed, `ptb/v1/<bed_id>/safety/estop`, published by the lab's safety
/// gateway: any sample, whatever its payload, means stop at once (the hard-wired E-stop chain
/// of the cell stays the primary protection).
pub fn safety_estop(bed_id: &str) -> String {
    format!("{PREFIX}/{bed_id}/safety/estop")
}

/// A bed id that cannot be used in a key expression ([`validate_bed_id`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BedIdError {
    /// The id is empty.
    #[error("bed id must not be empty")]
    Empty,
    /// The id is longer than [`MAX_BED_ID_LEN`] characters.
    #[error("bed id is {chars} characters long; at most {MAX_BED_ID_LEN} are allowed")]
    TooLong {
        /// Its length, characters.
        chars: usize,
    },
    /// The id holds a character other than an ASCII letter, a digit, `_` or `-`.
    #[error(
        "bed id {id:?} contains {character:?} at position {position}; \
         only ASCII letters, digits, '_' and '-' are allowed"
    )]
    Character {
        /// The id.
        id: String,
        /// The first character not allowed.
        character: char,
        /// Its position, characters from 0.
        position: usize,
    },
}

/// Checks a bed id: non-empty, at most 64 characters, only ASCII letters,
/// digits, `_` and `-`. The error says what is wrong and where.
pub fn validate_bed_id(bed_id: &str) -> Result<(), BedIdError> {
    if bed_id.is_empty() {
        return Err(BedIdError::Empty);
    }
    let chars = bed_id.chars().count();
    if chars > MAX_BED_ID_LEN {
        return Err(BedIdError::TooLong { chars });
    }
    match bed_id
        .chars()
        .enumerate()
        .find(|(_, c)| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
    {
        Some((position, character)) => Err(BedIdError::Character {
            id: bed_id.to_owned(),
            character,
            position,
        }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{
        DaemonState, DriverPedals, DynoMeasurement, DynoSetpoint, LoopStatistics,
        PowertrainTelemetry,
    };

    #[test]
    fn keys_are_versioned_and_per_bed() {
        assert_eq!(PREFIX, format!("ptb/v{}", crate::PROTOCOL_VERSION));
        assert_eq!(key::<DynoSetpoint>("bed1"), "ptb/v1/bed1/dyno/setpoint");
        assert_eq!(
            key::<DynoMeasurement>("bed1"),
            "ptb/v1/bed1/dyno/measurement"
        );
        assert_eq!(key::<DriverPedals>("b-2"), "ptb/v1/b-2/driver/pedals");
        assert_eq!(
            key::<PowertrainTelemetry>("b_3"),
            "ptb/v1/b_3/powertrain/telemetry"
        );
        assert_eq!(key::<DaemonState>("X"), "ptb/v1/X/daemon/state");
        assert_eq!(key::<LoopStatistics>("bed1"), "ptb/v1/bed1/daemon/loop");
        assert_eq!(bed_liveliness("bed1"), "ptb/v1/bed1/alive/bed");
        assert_eq!(daemon_liveliness("bed1"), "ptb/v1/bed1/alive/daemon");
        assert_eq!(daemon_claims("bed1"), "ptb/v1/bed1/claim/daemon");
        assert_eq!(daemon_control("bed1"), "ptb/v1/bed1/daemon/control");
        assert_eq!(daemon_status("bed1"), "ptb/v1/bed1/daemon/status");
        assert_eq!(safety_estop("bed1"), "ptb/v1/bed1/safety/estop");
    }

    #[test]
    fn bed_ids_are_checked() {
        assert_eq!(validate_bed_id("Bed_01-a"), Ok(()));
        assert_eq!(validate_bed_id(&"a".repeat(64)), Ok(()));
        assert_eq!(validate_bed_id(""), Err(BedIdError::Empty));
        assert_eq!(
            validate_bed_id("").unwrap_err().to_string(),
            "bed id must not be empty"
        );
        assert_eq!(
            validate_bed_id(&"a".repeat(65)).unwrap_err().to_string(),
            "bed id is 65 characters long; at most 64 are allowed"
        );
        assert!(matches!(
            validate_bed_id("bed/1"),
            Err(BedIdError::Character {
                character: '/',
                position: 3,
                ..
            })
        ));
        assert_eq!(
            validate_bed_id("bed/1").unwrap_err().to_string(),
            "bed id \"bed/1\" contains '/' at position 3; \
             only ASCII letters, digits, '_' and '-' are allowed"
        );
        for bad in ["bed*", "bed 1", "bed$", "bé", "**", "a?b", "a#b"] {
            assert!(validate_bed_id(bad).is_err(), "{bad}");
        }
    }
}
