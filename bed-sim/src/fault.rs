//! Fault injection: what a misbehaving bed does, as data.
//!
//! A [`Fault`] is a kind with its parameters and a window in bed time (`at_s`, `duration_s`;
//! no duration: to the end of the run). Faults come from the `[faults]` table of the bed
//! configuration ([`FaultsConfig`]) or, at run time, from the JSON of the simulator-only key
//! `ptb/v1/<bed>/sim/fault` ([`Fault::from_json`]); both are validated by the same code, and
//! every error names the field and the rule.
//!
//! The [`Injector`] applies the active faults: to each measurement the bed is about to
//! publish ([`Injector::measurement`]: values changed, dropped, repeated, held back, delayed,
//! garbled), to the plant before each step ([`Injector::plant`]: a dyno torque limit, a
//! powertrain derate), and it says when the process must crash ([`Injector::crash`]). Time is
//! the measurement's `bed_time_s` (an argument, never a clock); the randomness (loss,
//! duplication, garbage, jitter) is xoshiro256++ seeded with `faults.seed`, so the same
//! measurements give the same faults in lock-step. The shells in `bed-sim-node` do the I/O:
//! publish, sleep, exit.

use std::collections::BTreeMap;

use ptb_protocol::{status, DynoMeasurement};
use serde::{Deserialize, Serialize};

use crate::config::ConfigError;
use crate::noise::GaussianNoise;

/// The fields of one fault as written (TOML table or JSON object): `fault`, its parameters,
/// `at_s`, `duration_s`.
pub type FaultFields = BTreeMap<String, toml::Value>;

/// The `[faults]` table: a seed and the faults to inject into every run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultsConfig {
    /// Seed of the faults' randomness (loss, duplication, garbage, jitter); default 1.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// The faults, each a table `{ fault = "<kind>", ...parameters, at_s, duration_s }`.
    #[serde(default)]
    pub inject: Vec<FaultFields>,
}

fn default_seed() -> u64 {
    1
}

impl Default for FaultsConfig {
    fn default() -> Self {
        Self {
            seed: default_seed(),
            inject: Vec::new(),
        }
    }
}

impl FaultsConfig {
    /// The faults, validated.
    ///
    /// # Errors
    /// The first broken rule, naming `faults.inject[i].<field>`.
    pub fn faults(&self) -> Result<Vec<Fault>, ConfigError> {
        if self.inject.len() > MAX_FAULTS {
            return Err(ConfigError::new(
                "faults.inject",
                format!("has {} faults: at most {MAX_FAULTS}", self.inject.len()),
            ));
        }
        self.inject
            .iter()
            .enumerate()
            .map(|(i, fields)| Fault::from_fields(fields, &format!("faults.inject[{i}]")))
            .collect()
    }
}

/// What the random payload of a `garbage` fault is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Garbage {
    /// A well-formed measurement whose torque is NaN.
    Nan,
    /// Seeded random bytes of a measurement's length (the encapsulation header kept).
    Bytes,
}

/// A status flag a `status` fault raises, by its protocol name.
const STATUS_FLAGS: [(&str, u32); 4] = [
    ("DYNO_FAULT", status::DYNO_FAULT),
    ("TORQUE_OVERRANGE", status::TORQUE_OVERRANGE),
    ("SPEED_OVERRANGE", status::SPEED_OVERRANGE),
    ("NOT_READY", status::NOT_READY),
];

/// A kind of fault with its parameters.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "fault", rename_all = "snake_case")]
pub enum FaultKind {
    /// Each measurement is lost (not published) with probability `fraction` (1: all).
    Loss {
        /// Probability, in [0, 1].
        fraction: f64,
    },
    /// Each measurement is published `delay_s` plus a uniform `[0, jitter_s)` late.
    Delay {
        /// Fixed delay, s, in [0, 10].
        delay_s: f64,
        /// Extra random delay, s, in [0, 10].
        jitter_s: f64,
    },
    /// The measured values (bed time, torque, speed, status) stay those of the first
    /// measurement of the window; sequence numbers and echoes go on.
    Freeze,
    /// Each measurement is published twice with probability `fraction`.
    Duplicate {
        /// Probability, in [0, 1].
        fraction: f64,
    },
    /// Measurements are swapped in pairs: one held back and published after the next.
    Reorder,
    /// `torque_nm` added to the measured torque.
    TorqueSpike {
        /// Added torque, N·m (finite).
        torque_nm: f64,
    },
    /// The measured torque replaced by `torque_nm` (default 1e300: huge, finite).
    HugeTorque {
        /// The torque, N·m (finite).
        torque_nm: f64,
    },
    /// With probability `fraction`, the measurement replaced by garbage.
    Garbage {
        /// `nan` or `bytes`.
        payload: Garbage,
        /// Probability, in [0, 1].
        fraction: f64,
    },
    /// With probability `fraction`, the measurement sent with header version `version`.
    WrongVersion {
        /// The protocol version written (not 1).
        version: u16,
        /// Probability, in [0, 1].
        fraction: f64,
    },
    /// Status flags raised in every measurement.
    Status {
        /// The flags, by name (`DYNO_FAULT`, `TORQUE_OVERRANGE`, `SPEED_OVERRANGE`,
        /// `NOT_READY`).
        flags: Vec<String>,
        /// The same, as bits.
        #[serde(skip)]
        bits: u32,
    },
    /// The dyno's torque limited to ±`max_torque_nm` (a saturated drive).
    TorqueSaturation {
        /// The limit, N·m (> 0).
        max_torque_nm: f64,
    },
    /// The powertrain's driving torque at its output scaled by `factor` (e.g. an e-machine
    /// derated for over-temperature).
    Derate {
        /// The factor, in [0, 1].
        factor: f64,
    },
    /// The process exits at `at_s` without a goodbye (no token undeclared); with
    /// `restart_after_s`, a new bed-sim process starts that long after.
    Crash {
        /// Delay of the restart, s (none: no restart).
        #[serde(skip_serializing_if = "Option::is_none")]
        restart_after_s: Option<f64>,
    },
}

impl FaultKind {
    /// Whether it changes measurements (the others act on the plant or the process).
    pub fn acts_on_measurements(&self) -> bool {
        !matches!(
            self,
            FaultKind::TorqueSaturation { .. } | FaultKind::Derate { .. } | FaultKind::Crash { .. }
        )
    }
}

/// The kinds, as written in `fault`.
pub const KINDS: [&str; 13] = [
    "loss",
    "delay",
    "freeze",
    "duplicate",
    "reorder",
    "torque_spike",
    "huge_torque",
    "garbage",
    "wrong_version",
    "status",
    "torque_saturation",
    "derate",
    "crash",
];

/// One fault: its kind and its window in bed time.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Fault {
    /// What it does.
    #[serde(flatten)]
    pub kind: FaultKind,
    /// Bed time at which it begins, s (≥ 0).
    pub at_s: f64,
    /// How long it lasts, s (none: to the end of the run).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f64>,
}

/// Reads the fields of one fault, naming each as `<path>.<field>`.
struct Reader<'a> {
    fields: &'a FaultFields,
    path: &'a str,
}

impl Reader<'_> {
    fn error(&self, field: &str, rule: impl Into<String>) -> ConfigError {
        ConfigError::new(format!("{}.{field}", self.path), rule)
    }

    fn number(&self, field: &str) -> Result<Option<f64>, ConfigError> {
        match self.fields.get(field) {
            None => Ok(None),
            Some(toml::Value::Float(x)) => Ok(Some(*x)),
            Some(toml::Value::Integer(i)) => Ok(Some(*i as f64)),
            Some(other) => {
                Err(self.error(field, format!("must be a number, got {}", other.type_str())))
            }
        }
    }

    /// A number in `[low, high]`, `default` when absent.
    fn within(&self, field: &str, default: f64, low: f64, high: f64) -> Result<f64, ConfigError> {
        let x = self.number(field)?.unwrap_or(default);
        if x.is_finite() && (low..=high).contains(&x) {
            Ok(x)
        } else {
            Err(self.error(field, format!("must be within [{low}, {high}], got {x}")))
        }
    }

    fn required(&self, field: &str, low: f64, high: f64) -> Result<f64, ConfigError> {
        if self.fields.contains_key(field) {
            self.within(field, 0.0, low, high)
        } else {
            Err(self.error(field, "is missing"))
        }
    }

    fn string(&self, field: &str) -> Result<Option<&str>, ConfigError> {
        match self.fields.get(field) {
            None => Ok(None),
            Some(toml::Value::String(s)) => Ok(Some(s)),
            Some(other) => {
                Err(self.error(field, format!("must be a string, got {}", other.type_str())))
            }
        }
    }

    fn fraction(&self) -> Result<f64, ConfigError> {
        self.within("fraction", 1.0, 0.0, 1.0)
    }

    fn kind(&self) -> Result<FaultKind, ConfigError> {
        let name = self.string("fault")?.ok_or_else(|| {
            self.error("fault", format!("is missing (one of {})", KINDS.join(", ")))
        })?;
        let known: &[&str] = match name {
            "loss" | "duplicate" => &["fraction"],
            "delay" => &["delay_s", "jitter_s"],
            "freeze" | "reorder" => &[],
            "torque_spike" | "huge_torque" => &["torque_nm"],
            "garbage" => &["payload", "fraction"],
            "wrong_version" => &["version", "fraction"],
            "status" => &["flags"],
            "torque_saturation" => &["max_torque_nm"],
            "derate" => &["factor"],
            "crash" => &["restart_after_s"],
            other => {
                return Err(self.error(
                    "fault",
                    format!("must be one of {}, got `{other}`", KINDS.join(", ")),
                ))
            }
        };
        if let Some(unknown) = self.fields.keys().find(|k| {
            !["fault", "at_s", "duration_s"].contains(&k.as_str()) && !known.contains(&k.as_str())
        }) {
            let expected = if known.is_empty() {
                "none besides fault, at_s, duration_s".to_owned()
            } else {
                known.join(", ")
            };
            return Err(self.error(
                unknown,
                format!("is not a parameter of `{name}` (its parameters: {expected})"),
            ));
        }
        Ok(match name {
            "loss" => FaultKind::Loss {
                fraction: self.fraction()?,
            },
            "delay" => FaultKind::Delay {
                delay_s: self.required("delay_s", 0.0, 10.0)?,
                jitter_s: self.within("jitter_s", 0.0, 0.0, 10.0)?,
            },
            "freeze" => FaultKind::Freeze,
            "duplicate" => FaultKind::Duplicate {
                fraction: self.fraction()?,
            },
            "reorder" => FaultKind::Reorder,
            "torque_spike" => FaultKind::TorqueSpike {
                torque_nm: self.required("torque_nm", -f64::MAX, f64::MAX)?,
            },
            "huge_torque" => FaultKind::HugeTorque {
                torque_nm: self.within("torque_nm", 1e300, -f64::MAX, f64::MAX)?,
            },
            "garbage" => FaultKind::Garbage {
                payload: match self.string("payload")? {
                    None | Some("nan") => Garbage::Nan,
                    Some("bytes") => Garbage::Bytes,
                    Some(other) => {
                        return Err(self.error(
                            "payload",
                            format!("must be `nan` or `bytes`, got `{other}`"),
                        ))
                    }
                },
                fraction: self.fraction()?,
            },
            "wrong_version" => {
                let version = self.within("version", 2.0, 0.0, f64::from(u16::MAX))?;
                if version.fract() != 0.0 || version == f64::from(ptb_protocol::PROTOCOL_VERSION) {
                    return Err(self.error(
                        "version",
                        format!("must be a whole number other than 1, got {version}"),
                    ));
                }
                FaultKind::WrongVersion {
                    version: version as u16,
                    fraction: self.fraction()?,
                }
            }
            "status" => self.status()?,
            "torque_saturation" => FaultKind::TorqueSaturation {
                max_torque_nm: self.required("max_torque_nm", f64::MIN_POSITIVE, f64::MAX)?,
            },
            "derate" => FaultKind::Derate {
                factor: self.required("factor", 0.0, 1.0)?,
            },
            _ => FaultKind::Crash {
                restart_after_s: match self.number("restart_after_s")? {
                    None => None,
                    Some(_) => Some(self.within("restart_after_s", 0.0, 0.0, 3600.0)?),
                },
            },
        })
    }

    fn status(&self) -> Result<FaultKind, ConfigError> {
        let names = [
            "DYNO_FAULT",
            "TORQUE_OVERRANGE",
            "SPEED_OVERRANGE",
            "NOT_READY",
        ];
        let rule = || format!("must be a non-empty array of {}", names.join(", "));
        let Some(toml::Value::Array(values)) = self.fields.get("flags") else {
            return Err(self.error("flags", rule()));
        };
        let mut flags = Vec::new();
        let mut bits = 0;
        for value in values {
            let bit = value
                .as_str()
                .and_then(|name| STATUS_FLAGS.iter().find(|(n, _)| *n == name))
                .ok_or_else(|| self.error("flags", format!("{}, got {value}", rule())))?;
            flags.push(bit.0.to_owned());
            bits |= bit.1;
        }
        if bits == 0 {
            return Err(self.error("flags", rule()));
        }
        Ok(FaultKind::Status { flags, bits })
    }
}

impl Fault {
    /// A fault from its fields (a `[[faults.inject]]` table or the run-time JSON); errors name
    /// `<path>.<field>`.
    ///
    /// # Errors
    /// A missing or unknown field, a value of the wrong type or out of its range.
    pub fn from_fields(fields: &FaultFields, path: &str) -> Result<Fault, ConfigError> {
        let reader = Reader { fields, path };
        let kind = reader.kind()?;
        let at_s = reader.within("at_s", 0.0, 0.0, 1e9)?;
        let duration_s = match reader.number("duration_s")? {
            None => None,
            Some(_) => Some(reader.within("duration_s", 0.0, 0.0, 1e9)?),
        };
        Ok(Fault {
            kind,
            at_s,
            duration_s,
        })
    }

    /// A fault from the JSON of `ptb/v1/<bed>/sim/fault`; `now_s` (the bed's time) is its
    /// `at_s` when it gives none. Errors name the field as `fault.<field>`.
    ///
    /// # Errors
    /// Text that is no JSON object, or any error of [`Fault::from_fields`].
    pub fn from_json(text: &str, now_s: f64) -> Result<Fault, ConfigError> {
        let fields: FaultFields = serde_json::from_str(text).map_err(|e| {
            ConfigError::new("fault", format!("is not a JSON object of fields: {e}"))
        })?;
        let mut fault = Fault::from_fields(&fields, "fault")?;
        if !fields.contains_key("at_s") {
            fault.at_s = now_s;
        }
        Ok(fault)
    }

    /// Whether the fault is active at bed time `t_s`.
    pub fn active(&self, t_s: f64) -> bool {
        t_s >= self.at_s && self.duration_s.is_none_or(|d| t_s < self.at_s + d)
    }

    /// The fault as JSON, in the form it is given (what a reply and the log say was applied).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// Where the plant is changed by the active faults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantFaults {
    /// The dyno's torque limit, N·m (none: the configured one).
    pub dyno_max_torque_nm: Option<f64>,
    /// The factor on the powertrain's driving torque (1: none).
    pub derate: f64,
}

impl PlantFaults {
    /// No plant fault.
    pub const NONE: PlantFaults = PlantFaults {
        dyno_max_torque_nm: None,
        derate: 1.0,
    };

    /// The dyno torque `torque_nm` its controller asks for, within the injected limit.
    pub fn dyno_torque_nm(&self, torque_nm: f64) -> f64 {
        self.dyno_max_torque_nm
            .map_or(torque_nm, |max| torque_nm.clamp(-max, max))
    }

    /// The powertrain's output torque with its driving part derated (drag unchanged).
    pub fn powertrain_torque_nm(&self, torque_nm: f64) -> f64 {
        if torque_nm > 0.0 {
            torque_nm * self.derate
        } else {
            torque_nm
        }
    }
}

/// A payload to publish instead of a measurement.
#[derive(Clone, Debug, PartialEq)]
pub enum Payload {
    /// A measurement, encoded as it is (maybe invalid: NaN, another version).
    Message(DynoMeasurement),
    /// Raw bytes.
    Bytes(Vec<u8>),
}

/// One publication: a payload and how late to publish it, s.
#[derive(Clone, Debug, PartialEq)]
pub struct Emission {
    /// What to publish.
    pub payload: Payload,
    /// Delay from now, s (0: at once).
    pub delay_s: f64,
}

/// A fault that began or ended.
#[derive(Clone, Debug, PartialEq)]
pub struct FaultTransition {
    /// The fault.
    pub fault: Fault,
    /// True: it began; false: it ended.
    pub began: bool,
}

/// The most faults an injector holds, configured and added at run time together.
pub const MAX_FAULTS: usize = 16;

/// The most copies of one measurement the faults publish (each active `duplicate` doubles
/// them, up to this many).
pub const MAX_COPIES: usize = 4;

/// The active faults applied to the bed's measurements and plant.
#[derive(Clone, Debug)]
pub struct Injector {
    faults: Vec<(Fault, bool)>,
    seed: u64,
    random: GaussianNoise,
    frozen: Option<DynoMeasurement>,
    held: Option<DynoMeasurement>,
    /// Measurements changed, dropped or garbled so far.
    applied: u64,
}

/// A fault added at run time while [`MAX_FAULTS`] are held already ([`Injector::add`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{MAX_FAULTS} faults are held already (configured and added): no more")]
pub struct TooManyFaults;

impl Injector {
    /// The faults of `config`, for a run from bed time 0.
    ///
    /// # Errors
    /// The first invalid fault (see [`FaultsConfig::faults`]).
    pub fn new(config: &FaultsConfig) -> Result<Self, ConfigError> {
        Ok(Self {
            faults: config.faults()?.into_iter().map(|f| (f, false)).collect(),
            seed: config.seed,
            random: GaussianNoise::new(config.seed),
            frozen: None,
            held: None,
            applied: 0,
        })
    }

    /// A new run: every fault (configured or added at run time) from bed time 0 again, and
    /// the seed again.
    pub fn restart(&mut self) {
        for (_, active) in &mut self.faults {
            *active = false;
        }
        self.random = GaussianNoise::new(self.seed);
        self.frozen = None;
        self.held = None;
    }

    /// Adds a fault (given at run time); refused when [`MAX_FAULTS`] are held already.
    pub fn add(&mut self, fault: Fault) -> Result<(), TooManyFaults> {
        if self.faults.len() >= MAX_FAULTS {
            return Err(TooManyFaults);
        }
        self.faults.push((fault, false));
        Ok(())
    }

    /// Whether any fault is configured or added.
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// Measurements changed, dropped or garbled so far.
    pub fn applied(&self) -> u64 {
        self.applied
    }

    /// The faults that began or ended by bed time `t_s` since the last call (for the log).
    pub fn transitions(&mut self, t_s: f64) -> Vec<FaultTransition> {
        let mut out = Vec::new();
        for (fault, was) in &mut self.faults {
            let now = fault.active(t_s);
            if now != *was {
                *was = now;
                out.push(FaultTransition {
                    fault: fault.clone(),
                    began: now,
                });
            }
        }
        out
    }

    fn active(&self, t_s: f64) -> impl Iterator<Item = &FaultKind> {
        self.faults
            .iter()
            .filter(move |(f, _)| f.active(t_s))
            .map(|(f, _)| &f.kind)
    }

    /// The plant's faults at bed time `t_s` (the tightest limit and the smallest factor of
    /// those active).
    pub fn plant(&self, t_s: f64) -> PlantFaults {
        let mut plant = PlantFaults::NONE;
        for kind in self.active(t_s) {
            match *kind {
                FaultKind::TorqueSaturation { max_torque_nm } => {
                    plant.dyno_max_torque_nm = Some(
                        plant
                            .dyno_max_torque_nm
                            .map_or(max_torque_nm, |m| m.min(max_torque_nm)),
                    );
                }
                FaultKind::Derate { factor } => plant.derate = plant.derate.min(factor),
                _ => {}
            }
        }
        plant
    }

    /// A crash due at bed time `t_s`: `Some(restart_after_s)`.
    pub fn crash(&self, t_s: f64) -> Option<Option<f64>> {
        self.active(t_s).find_map(|kind| match kind {
            FaultKind::Crash { restart_after_s } => Some(*restart_after_s),
            _ => None,
        })
    }

    /// What to publish for measurement `m`, at its bed time: nothing, the measurement
    /// changed, garbage, or several publications, each with its delay.
    pub fn measurement(&mut self, m: DynoMeasurement) -> Vec<Emission> {
        let t_s = m.bed_time_s;
        let kinds: Vec<FaultKind> = self
            .active(t_s)
            .filter(|kind| kind.acts_on_measurements())
            .cloned()
            .collect();
        if kinds.is_empty() {
            self.frozen = None;
            return match self.held.take() {
                // A measurement held back by a reorder that ended goes out after this one.
                Some(held) => vec![now(Payload::Message(m)), now(Payload::Message(held))],
                None => vec![now(Payload::Message(m))],
            };
        }
        self.applied += 1;
        let mut m = m;
        let mut garbage = None;
        let freeze = kinds.contains(&FaultKind::Freeze);
        if !freeze {
            self.frozen = None;
        }
        for kind in &kinds {
            match *kind {
                FaultKind::Freeze => {
                    let frozen = *self.frozen.get_or_insert(m);
                    m.bed_time_s = frozen.bed_time_s;
                    m.shaft_torque_nm = frozen.shaft_torque_nm;
                    m.speed_rad_s = frozen.speed_rad_s;
                    m.status = frozen.status;
                }
                FaultKind::TorqueSpike { torque_nm } => m.shaft_torque_nm += torque_nm,
                FaultKind::HugeTorque { torque_nm } => m.shaft_torque_nm = torque_nm,
                FaultKind::Status { bits, .. } => m.status |= bits,
                FaultKind::WrongVersion { version, fraction } if self.draw(fraction) => {
                    m.header.protocol_version = version;
                }
                FaultKind::Garbage { payload, fraction } if self.draw(fraction) => {
                    garbage = Some(payload);
                }
                _ => {}
            }
        }
        let payload = match garbage {
            None => Payload::Message(m),
            Some(Garbage::Nan) => Payload::Message(DynoMeasurement {
                shaft_torque_nm: f64::NAN,
                ..m
            }),
            Some(Garbage::Bytes) => Payload::Bytes(self.bytes(&m)),
        };
        let mut out = vec![now(payload)];
        for kind in &kinds {
            match *kind {
                FaultKind::Loss { fraction } if self.draw(fraction) => out.clear(),
                FaultKind::Duplicate { fraction } if self.draw(fraction) => {
                    let copies = out.len().min(MAX_COPIES.saturating_sub(out.len()));
                    out.extend_from_within(..copies);
                }
                FaultKind::Delay { delay_s, jitter_s } => {
                    let late = delay_s + jitter_s * self.uniform();
                    for e in &mut out {
                        e.delay_s += late;
                    }
                }
                _ => {}
            }
        }
        if kinds.contains(&FaultKind::Reorder) {
            match (self.held.take(), out.first()) {
                (Some(held), _) => out.push(now(Payload::Message(held))),
                (
                    None,
                    Some(Emission {
                        payload: Payload::Message(first),
                        ..
                    }),
                ) => {
                    self.held = Some(*first);
                    out.remove(0);
                }
                (None, _) => {}
            }
        }
        out
    }

    /// True with probability `fraction` (1: always, without a draw; 0: never).
    fn draw(&mut self, fraction: f64) -> bool {
        if fraction >= 1.0 {
            true
        } else {
            fraction > 0.0 && self.uniform() < fraction
        }
    }

    fn uniform(&mut self) -> f64 {
        self.random.uniform()
    }

    /// Random bytes of an encoded measurement's length behind a valid encapsulation header:
    /// the header version, the length and every field garbage.
    fn bytes(&mut self, m: &DynoMeasurement) -> Vec<u8> {
        let mut bytes = ptb_protocol::encode(m);
        for b in bytes.iter_mut().skip(4) {
            *b = (self.random.next_u64() >> 56) as u8;
        }
        bytes
    }
}

fn now(payload: Payload) -> Emission {
    Emission {
        payload,
        delay_s: 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ptb_protocol::Header;

    fn fields(toml_text: &str) -> FaultFields {
        toml::from_str(toml_text).unwrap()
    }

    fn one(toml_text: &str) -> Result<Fault, ConfigError> {
        Fault::from_fields(&fields(toml_text), "faults.inject[0]")
    }

    fn measurement(k: u64) -> DynoMeasurement {
        DynoMeasurement {
            header: Header::new(k, 0),
            setpoint_sequence: k,
            bed_time_s: k as f64 * 0.01,
            shaft_torque_nm: 100.0 + k as f64,
            speed_rad_s: 10.0,
            status: 0,
            run_id: 7,
        }
    }

    fn injector(faults: &str, seed: u64) -> Injector {
        let config: FaultsConfig = toml::from_str(&format!("seed = {seed}\n{faults}")).unwrap();
        Injector::new(&config).unwrap()
    }

    fn messages(e: &[Emission]) -> Vec<DynoMeasurement> {
        e.iter()
            .map(|e| match &e.payload {
                Payload::Message(m) => *m,
                Payload::Bytes(_) => panic!("bytes"),
            })
            .collect()
    }

    #[test]
    fn errors_name_the_field_and_the_rule() {
        let cases = [
            (
                "at_s = 1",
                "faults.inject[0].fault is missing (one of loss, delay",
            ),
            (
                "fault = \"melt\"",
                "faults.inject[0].fault must be one of loss",
            ),
            (
                "fault = \"loss\"\nfraction = 1.5",
                "faults.inject[0].fraction must be within [0, 1], got 1.5",
            ),
            (
                "fault = \"loss\"\nfraction = \"half\"",
                "faults.inject[0].fraction must be a number, got string",
            ),
            ("fault = \"delay\"", "faults.inject[0].delay_s is missing"),
            (
                "fault = \"freeze\"\nfraction = 1",
                "faults.inject[0].fraction is not a parameter of `freeze`",
            ),
            (
                "fault = \"status\"\nflags = [\"ON_FIRE\"]",
                "faults.inject[0].flags must be a non-empty array of DYNO_FAULT",
            ),
            (
                "fault = \"status\"\nflags = []",
                "faults.inject[0].flags must be a non-empty array",
            ),
            (
                "fault = \"wrong_version\"\nversion = 1",
                "faults.inject[0].version must be a whole number other than 1, got 1",
            ),
            (
                "fault = \"derate\"\nfactor = -0.1",
                "faults.inject[0].factor must be within [0, 1]",
            ),
            (
                "fault = \"torque_saturation\"\nmax_torque_nm = 0",
                "faults.inject[0].max_torque_nm must be within",
            ),
            (
                "fault = \"garbage\"\npayload = \"soup\"",
                "faults.inject[0].payload must be `nan` or `bytes`, got `soup`",
            ),
            (
                "fault = \"loss\"\nat_s = -1",
                "faults.inject[0].at_s must be within [0, 1000000000], got -1",
            ),
            (
                "fault = \"loss\"\nduration_s = true",
                "faults.inject[0].duration_s must be a number, got boolean",
            ),
        ];
        for (text, want) in cases {
            let got = one(text).unwrap_err().to_string();
            assert!(got.starts_with(want), "{text}: {got}");
        }
        let json = Fault::from_json("{\"fault\": \"loss\", \"fraction\": 2}", 0.0).unwrap_err();
        assert_eq!(
            json.to_string(),
            "fault.fraction must be within [0, 1], got 2"
        );
        let json = Fault::from_json("[1]", 0.0).unwrap_err();
        assert!(
            json.to_string().starts_with("fault is not a JSON object"),
            "{json}"
        );
    }

    #[test]
    fn json_and_toml_give_the_same_fault_and_it_reads_back() {
        let from_toml = one("fault = \"status\"\nflags = [\"DYNO_FAULT\", \"NOT_READY\"]\nat_s = 2\nduration_s = 0.5").unwrap();
        let json = from_toml.to_json();
        assert_eq!(
            json,
            r#"{"fault":"status","flags":["DYNO_FAULT","NOT_READY"],"at_s":2.0,"duration_s":0.5}"#
        );
        assert_eq!(Fault::from_json(&json, 99.0).unwrap(), from_toml);
        // No `at_s`: from the bed's time now.
        let now = Fault::from_json(r#"{"fault": "huge_torque"}"#, 3.25).unwrap();
        assert_eq!(now.at_s, 3.25);
        assert_eq!(now.kind, FaultKind::HugeTorque { torque_nm: 1e300 });
        assert_eq!(now.duration_s, None);
    }

    #[test]
    fn a_window_is_half_open_in_bed_time() {
        let f = one("fault = \"freeze\"\nat_s = 1\nduration_s = 0.5").unwrap();
        assert!(!f.active(0.999) && f.active(1.0) && f.active(1.499) && !f.active(1.5));
        assert!(one("fault = \"freeze\"\nat_s = 1").unwrap().active(1e6));
    }

    #[test]
    fn value_faults_change_only_their_field() {
        let mut i = injector(
            "[[inject]]\nfault = \"torque_spike\"\ntorque_nm = 5000\nat_s = 0.02\nduration_s = 0.02\n\
             [[inject]]\nfault = \"status\"\nflags = [\"TORQUE_OVERRANGE\"]\nat_s = 0.03",
            1,
        );
        let out: Vec<_> = (0..5)
            .map(|k| messages(&i.measurement(measurement(k)))[0])
            .collect();
        let torques: Vec<_> = out.iter().map(|m| m.shaft_torque_nm).collect();
        assert_eq!(torques, [100.0, 101.0, 5102.0, 5103.0, 104.0]);
        let flags: Vec<_> = out.iter().map(|m| m.status).collect();
        assert_eq!(flags, [0, 0, 0, 2, 2]);
        assert_eq!(i.applied(), 3);
    }

    #[test]
    fn freeze_repeats_the_values_and_goes_on_counting() {
        let mut i = injector(
            "[[inject]]\nfault = \"freeze\"\nat_s = 0.01\nduration_s = 0.02",
            1,
        );
        let out: Vec<_> = (0..4)
            .map(|k| messages(&i.measurement(measurement(k)))[0])
            .collect();
        assert_eq!(out[2].bed_time_s, out[1].bed_time_s);
        assert_eq!(out[2].shaft_torque_nm, 101.0);
        assert_eq!(out[2].header.sequence_number, 2);
        assert_eq!(out[2].setpoint_sequence, 2);
        assert_eq!(out[3], measurement(3));
    }

    #[test]
    fn reorder_swaps_pairs_and_duplicate_repeats() {
        let mut i = injector("[[inject]]\nfault = \"reorder\"\nduration_s = 0.035", 1);
        let seqs: Vec<Vec<u64>> = (0..5)
            .map(|k| {
                messages(&i.measurement(measurement(k)))
                    .iter()
                    .map(|m| m.header.sequence_number)
                    .collect()
            })
            .collect();
        // 3 is held when the window ends at 0.035 s: it goes out after 4.
        assert_eq!(
            seqs,
            [vec![], vec![1, 0], vec![], vec![3, 2], vec![4]].map(Vec::from)
        );
        let mut i = injector("[[inject]]\nfault = \"duplicate\"", 1);
        assert_eq!(
            messages(&i.measurement(measurement(3))),
            [measurement(3); 2]
        );
        // Duplicates on duplicates: at most MAX_COPIES, however many are active.
        let five = "[[inject]]\nfault = \"duplicate\"\n".repeat(5);
        let mut i = injector(&five, 1);
        assert_eq!(
            messages(&i.measurement(measurement(3))),
            [measurement(3); MAX_COPIES]
        );
    }

    #[test]
    fn faults_are_bounded_configured_and_added() {
        let mut i = injector(&"[[inject]]\nfault = \"loss\"\n".repeat(MAX_FAULTS - 1), 1);
        let fault = || Fault::from_json(r#"{"fault": "duplicate"}"#, 0.0).unwrap();
        i.add(fault()).unwrap();
        assert_eq!(i.add(fault()), Err(TooManyFaults));
        assert_eq!(
            i.add(fault()).unwrap_err().to_string(),
            "16 faults are held already (configured and added): no more"
        );
        let config: FaultsConfig =
            toml::from_str(&"[[inject]]\nfault = \"loss\"\n".repeat(MAX_FAULTS + 1)).unwrap();
        assert_eq!(
            Injector::new(&config).unwrap_err().to_string(),
            "faults.inject has 17 faults: at most 16"
        );
    }

    #[test]
    fn loss_is_seeded_and_near_its_fraction() {
        let lost = |seed| {
            let mut i = injector("[[inject]]\nfault = \"loss\"\nfraction = 0.3", seed);
            (0..10_000)
                .map(|k| i.measurement(measurement(k)).is_empty())
                .collect::<Vec<_>>()
        };
        let a = lost(5);
        assert_eq!(a, lost(5), "the same seed, the same losses");
        assert_ne!(a, lost(6));
        let n = a.iter().filter(|l| **l).count();
        assert!((2800..3200).contains(&n), "{n} of 10000 lost");
        let mut all = injector("[[inject]]\nfault = \"loss\"", 1);
        assert!((0..100).all(|k| all.measurement(measurement(k)).is_empty()));
    }

    #[test]
    fn delay_and_jitter_are_within_their_bounds() {
        let mut i = injector(
            "[[inject]]\nfault = \"delay\"\ndelay_s = 0.2\njitter_s = 0.1",
            3,
        );
        let delays: Vec<f64> = (0..1000)
            .map(|k| i.measurement(measurement(k))[0].delay_s)
            .collect();
        assert!(delays.iter().all(|d| (0.2..0.3).contains(d)));
        let mean = delays.iter().sum::<f64>() / 1000.0;
        assert!((mean - 0.25).abs() < 0.01, "mean {mean}");
    }

    #[test]
    fn garbage_and_versions_are_refused_by_the_decoder() {
        let mut nan = injector("[[inject]]\nfault = \"garbage\"", 1);
        let m = messages(&nan.measurement(measurement(1)))[0];
        let decoded = ptb_protocol::decode::<DynoMeasurement>(&ptb_protocol::encode(&m));
        assert!(
            matches!(decoded, Err(ptb_protocol::DecodeError::NonFinite { .. })),
            "{decoded:?}"
        );
        let mut bytes = injector("[[inject]]\nfault = \"garbage\"\npayload = \"bytes\"", 1);
        let Payload::Bytes(b) = &bytes.measurement(measurement(1))[0].payload else {
            panic!("bytes expected")
        };
        assert_eq!(b.len(), 76);
        assert!(ptb_protocol::decode::<DynoMeasurement>(b).is_err());
        let mut v = injector("[[inject]]\nfault = \"wrong_version\"\nversion = 2", 1);
        let m = messages(&v.measurement(measurement(1)))[0];
        assert_eq!(
            ptb_protocol::decode::<DynoMeasurement>(&ptb_protocol::encode(&m)),
            Err(ptb_protocol::DecodeError::WrongVersion {
                found: 2,
                expected: 1
            })
        );
    }

    #[test]
    fn plant_faults_and_crash_follow_their_windows() {
        let mut i = injector(
            "[[inject]]\nfault = \"torque_saturation\"\nmax_torque_nm = 800\nat_s = 1\n\
             [[inject]]\nfault = \"derate\"\nfactor = 0.4\nat_s = 2\nduration_s = 1\n\
             [[inject]]\nfault = \"crash\"\nrestart_after_s = 2\nat_s = 5",
            1,
        );
        assert_eq!(
            i.plant(0.5),
            PlantFaults {
                dyno_max_torque_nm: None,
                derate: 1.0
            }
        );
        assert_eq!(
            i.plant(2.5),
            PlantFaults {
                dyno_max_torque_nm: Some(800.0),
                derate: 0.4
            }
        );
        assert_eq!(i.plant(3.0).derate, 1.0);
        assert_eq!((i.crash(4.99), i.crash(5.0)), (None, Some(Some(2.0))));
        let m = DynoMeasurement {
            bed_time_s: 2.5,
            ..measurement(1)
        };
        assert_eq!(
            messages(&i.measurement(m)),
            [m],
            "plant faults leave measurements alone"
        );
        assert_eq!(i.applied(), 0);
        let began: Vec<_> = i
            .transitions(2.5)
            .iter()
            .map(|t| (t.fault.at_s, t.began))
            .collect();
        assert_eq!(began, [(1.0, true), (2.0, true)]);
        let ended: Vec<_> = i
            .transitions(3.5)
            .iter()
            .map(|t| (t.fault.at_s, t.began))
            .collect();
        assert_eq!(ended, [(2.0, false)]);
        i.add(Fault::from_json(r#"{"fault": "derate", "factor": 0.1}"#, 4.0).unwrap())
            .unwrap();
        assert_eq!(i.plant(4.0).derate, 0.1);
        i.restart();
        assert_eq!(
            i.plant(4.0).derate,
            0.1,
            "a new run keeps the run-time faults"
        );
        assert_eq!(i.transitions(0.5).len(), 0);
        assert_eq!(
            i.transitions(1.0).len(),
            1,
            "and logs their beginnings again"
        );
    }

    #[test]
    fn plant_faults_limit_the_dyno_and_derate_only_the_driving_torque() {
        let f = PlantFaults {
            dyno_max_torque_nm: Some(800.0),
            derate: 0.25,
        };
        assert_eq!(
            (
                f.dyno_torque_nm(1200.0),
                f.dyno_torque_nm(-900.0),
                f.dyno_torque_nm(10.0)
            ),
            (800.0, -800.0, 10.0)
        );
        assert_eq!(
            (f.powertrain_torque_nm(400.0), f.powertrain_torque_nm(-50.0)),
            (100.0, -50.0)
        );
        assert_eq!(PlantFaults::NONE.dyno_torque_nm(1e6), 1e6);
    }

    #[test]
    fn a_bed_configuration_with_faults_names_the_bad_field() {
        let text = include_str!("../../configs/bed-sim/conventional.toml");
        let good = format!("{text}\n[faults]\nseed = 9\n[[faults.inject]]\nfault = \"loss\"\nfraction = 0.5\nat_s = 1\n");
        let config = crate::BedConfig::from_toml_str(&good).unwrap();
        assert_eq!(config.faults.seed, 9);
        assert_eq!(
            config.faults.faults().unwrap()[0].kind,
            FaultKind::Loss { fraction: 0.5 }
        );
        let bad = good.replace("fraction = 0.5", "fraction = 0.5\nfactor = 1");
        assert_eq!(
            crate::BedConfig::from_toml_str(&bad)
                .unwrap_err()
                .to_string(),
            "faults.inject[0].factor is not a parameter of `loss` (its parameters: fraction)"
        );
        let unknown = good.replace("seed = 9", "seeds = 9");
        assert!(crate::BedConfig::from_toml_str(&unknown)
            .unwrap_err()
            .to_string()
            .starts_with("faults.seeds is not a known field"));
    }
}
