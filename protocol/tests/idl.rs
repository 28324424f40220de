//! The IDL schema (`idl/ptb.idl`, exported as `IDL`) matches the Rust types:
//! the same structs with the same member names, types and order, and the same
//! constants. The Rust side is read from the serde `Serialize` impls (what is
//! actually encoded), not from a hand-kept list.

use std::collections::BTreeMap;
use std::fmt;

use ptb_protocol::{
    present, status, DaemonState, DaemonView, DriveMode, DriverPedals, DynoMeasurement,
    DynoSetpoint, Header, LoopStatistics, Message, Percentiles, PowertrainTelemetry, RunPhase,
    SetpointMode, IDL,
};
use serde::ser::{self, Impossible, Serialize};

/// Struct name -> members as (IDL type, name), in order.
type Layouts = BTreeMap<String, Vec<(String, String)>>;

fn layouts_of<M: Message>(msg: &M) -> (String, Layouts) {
    let mut recorder = Recorder::default();
    let top = msg.serialize(&mut recorder).expect("record layout");
    (top, recorder.layouts)
}

#[test]
fn idl_structs_match_rust_serialization() {
    let idl = parse_idl_structs(IDL);
    let mut rust = Layouts::new();
    let mut record = |(top, layouts): (String, Layouts), type_name: &str| {
        assert_eq!(type_name, format!("ptb::{top}"));
        rust.extend(layouts);
    };
    record(layouts_of(&samples::setpoint()), DynoSetpoint::TYPE_NAME);
    record(
        layouts_of(&samples::measurement()),
        DynoMeasurement::TYPE_NAME,
    );
    record(layouts_of(&samples::pedals()), DriverPedals::TYPE_NAME);
    record(
        layouts_of(&samples::telemetry()),
        PowertrainTelemetry::TYPE_NAME,
    );
    record(layouts_of(&samples::state()), DaemonState::TYPE_NAME);
    record(
        layouts_of(&samples::loop_statistics()),
        LoopStatistics::TYPE_NAME,
    );
    record(layouts_of(&samples::view()), DaemonView::TYPE_NAME);

    assert_eq!(
        rust.keys().collect::<Vec<_>>(),
        [
            "DaemonState",
            "DaemonView",
            "DriverPedals",
            "DynoMeasurement",
            "DynoSetpoint",
            "Header",
            "LoopStatistics",
            "Percentiles",
            "PowertrainTelemetry"
        ]
    );
    assert_eq!(idl, rust);
    assert_eq!(
        rust["Header"],
        [
            ("uint16".to_owned(), "protocol_version".to_owned()),
            ("uint64".to_owned(), "sequence_number".to_owned()),
            ("uint64".to_owned(), "publish_time_ns".to_owned()),
        ]
    );
    let doubles = |names: &[&str]| -> Vec<(String, String)> {
        names
            .iter()
            .map(|n| ("double".to_owned(), (*n).to_owned()))
            .collect()
    };
    assert_eq!(rust["Percentiles"], doubles(&["p50", "p99", "p999", "max"]));
    let member = |ty: &str, name: &str| (ty.to_owned(), name.to_owned());
    let percentiles = |name: &str| member("Percentiles", name);
    assert_eq!(
        rust["LoopStatistics"],
        [
            member("Header", "header"),
            member("double", "test_time_s"),
            member("double", "rate_hz"),
            member("uint64", "steps"),
            member("uint64", "missed_deadlines"),
            percentiles("jitter_us"),
            percentiles("compute_us"),
            percentiles("measurement_age_us"),
            percentiles("rtt_us"),
            member("uint64", "run_id"),
        ]
    );
}

#[test]
fn idl_constants_match_rust() {
    let consts = parse_idl_constants(IDL);
    let expect = |module: &str, ty: &str, named: &[(&str, u64)]| {
        let want: Vec<(String, String, u64)> = named
            .iter()
            .map(|(name, value)| (ty.to_owned(), (*name).to_owned(), *value))
            .collect();
        assert_eq!(consts[module], want, "module {module}");
    };
    let modes = [
        ("SPEED", SetpointMode::Speed),
        ("SAFE_STOP", SetpointMode::SafeStop),
        ("IDLE", SetpointMode::Idle),
    ];
    expect(
        "SetpointMode",
        "uint8",
        &modes.map(|(n, v)| (n, u64::from(u8::from(v)))),
    );
    let drive = [
        ("OFF", DriveMode::Off),
        ("READY", DriveMode::Ready),
        ("DRIVE", DriveMode::Drive),
    ];
    expect(
        "DriveMode",
        "uint8",
        &drive.map(|(n, v)| (n, u64::from(u8::from(v)))),
    );
    let phases = [
        ("IDLE", RunPhase::Idle),
        ("LOADED", RunPhase::Loaded),
        ("RUNNING", RunPhase::Running),
        ("STOPPING", RunPhase::Stopping),
        ("FINISHED", RunPhase::Finished),
        ("FAULTED", RunPhase::Faulted),
        ("ARMED", RunPhase::Armed),
        ("STOPPED", RunPhase::Stopped),
    ];
    expect(
        "RunPhase",
        "uint8",
        &phases.map(|(n, v)| (n, u64::from(u8::from(v)))),
    );
    // Every value past the named ones is rejected, so the lists are complete.
    assert!(SetpointMode::try_from(3).is_err());
    assert!(DriveMode::try_from(3).is_err());
    assert!(RunPhase::try_from(8).is_err());

    let flags = |named: &[(&'static str, u32)]| -> Vec<(&'static str, u64)> {
        named.iter().map(|(n, v)| (*n, u64::from(*v))).collect()
    };
    expect(
        "status",
        "uint32",
        &flags(&[
            ("OK", status::OK),
            ("DYNO_FAULT", status::DYNO_FAULT),
            ("TORQUE_OVERRANGE", status::TORQUE_OVERRANGE),
            ("SPEED_OVERRANGE", status::SPEED_OVERRANGE),
            ("NOT_READY", status::NOT_READY),
        ]),
    );
    expect(
        "present",
        "uint32",
        &flags(&[
            ("STORAGE", present::STORAGE),
            ("ENGINE", present::ENGINE),
            ("EMACHINE", present::EMACHINE),
            ("GEAR", present::GEAR),
        ]),
    );
    assert_eq!(consts.len(), 5, "no other constant modules");
}

/// The `// offset N` comments of the IDL are the CDR body offsets, and the
/// `Body N bytes` comments the body lengths, computed from the member types.
#[test]
fn idl_offset_comments_are_right() {
    let layouts = parse_idl_structs(IDL);
    let mut checked = 0;
    for (name, body) in commented_structs(IDL) {
        let mut offset = 0;
        for (member, comment) in body {
            let (ty, _) = layouts[&name]
                .iter()
                .find(|(_, m)| *m == member)
                .expect("member in layout");
            let start = place(&layouts, ty, &mut offset);
            assert_eq!(comment, Some(start), "{name}.{member}");
            checked += 1;
        }
        if let Some(len) = body_len_comment(IDL, &name) {
            assert_eq!(len, offset, "body length of {name}");
        }
    }
    assert_eq!(checked, 3 + 7 + 7 + 6 + 14 + 12 + 4 + 10 + 22);
    let messages = [
        "DynoSetpoint",
        "DynoMeasurement",
        "DriverPedals",
        "PowertrainTelemetry",
        "DaemonState",
        "LoopStatistics",
        "DaemonView",
    ];
    let sizes: Vec<usize> = messages
        .iter()
        .map(|name| body_len_comment(IDL, name).expect("body length comment"))
        .collect();
    assert_eq!(sizes, [72, 72, 64, 120, 112, 192, 171]);
    assert_eq!(body_len_comment(IDL, "Percentiles"), None, "not a message");
}

/// `Percentiles` members start at 8-aligned body offsets, so its own
/// offset comments (relative to its start) are body offsets less that start.
#[test]
fn percentiles_start_eight_aligned() {
    let layouts = parse_idl_structs(IDL);
    let mut offset = 0;
    let mut starts = Vec::new();
    for (ty, name) in &layouts["LoopStatistics"] {
        let start = place(&layouts, ty, &mut offset);
        if ty == "Percentiles" {
            starts.push((name.as_str(), start));
        }
    }
    assert_eq!(offset, 192);
    assert_eq!(
        starts,
        [
            ("jitter_us", 56),
            ("compute_us", 88),
            ("measurement_age_us", 120),
            ("rtt_us", 152)
        ]
    );
    assert!(starts.iter().all(|(_, start)| start % 8 == 0));
}

/// Aligns `offset` for a value of IDL type `ty`, returns where it starts and
/// advances `offset` past it (nested structs are placed member by member).
fn place(layouts: &Layouts, ty: &str, offset: &mut usize) -> usize {
    let size = match ty {
        "boolean" | "int8" | "uint8" | "octet" => 1,
        "uint16" | "int16" => 2,
        "uint32" | "int32" | "float" => 4,
        "uint64" | "int64" | "double" => 8,
        nested => {
            let mut start = None;
            for (member_ty, _) in &layouts[nested] {
                let member_start = place(layouts, member_ty, offset);
                start.get_or_insert(member_start);
            }
            return start.expect("non-empty struct");
        }
    };
    *offset = offset.next_multiple_of(size);
    let start = *offset;
    *offset += size;
    start
}

/// A struct name and its members, each with the N of its `// offset N` comment.
type CommentedStruct = (String, Vec<(String, Option<usize>)>);

/// Every struct with its members' offset comments.
fn commented_structs(idl: &str) -> Vec<CommentedStruct> {
    let mut structs = Vec::new();
    let mut current: Option<CommentedStruct> = None;
    for line in idl.lines().map(str::trim) {
        if let Some(rest) = line.strip_prefix("struct ") {
            let name = rest.trim_end_matches('{').trim().to_owned();
            current = Some((name, Vec::new()));
        } else if line.starts_with("};") {
            structs.extend(current.take());
        } else if let Some((_, members)) = current.as_mut() {
            let (code, comment) = line.split_once("//").unwrap_or((line, ""));
            let Some(decl) = code.trim().strip_suffix(';') else {
                continue;
            };
            let member = decl.split_whitespace().last().expect("member name");
            let offset = comment
                .trim()
                .strip_prefix("offset ")
                .and_then(|rest| rest.split(|c: char| !c.is_ascii_digit()).next())
                .and_then(|digits| digits.parse().ok());
            members.push((member.to_owned(), offset));
        }
    }
    structs
}

/// The N of the "Body N bytes." comment right above `struct name`.
fn body_len_comment(idl: &str, name: &str) -> Option<usize> {
    let at = idl.find(&format!("struct {name} {{"))?;
    let comment = idl[..at]
        .lines()
        .rev()
        .find(|l| l.trim().starts_with("//"))?;
    let (_, rest) = comment.split_once("Body ")?;
    rest.split_whitespace().next()?.parse().ok()
}

#[test]
fn idl_has_one_outer_module_ptb() {
    let text = strip_comments(IDL);
    assert!(text.trim_start().starts_with("module ptb {"));
    assert!(text.trim_end().ends_with("};"));
}

/// IDL text without `//` and `/* */` comments.
fn strip_comments(idl: &str) -> String {
    let mut out = String::new();
    let mut rest = idl;
    while !rest.is_empty() {
        if let Some(after) = rest.strip_prefix("//") {
            rest = after.find('\n').map_or("", |i| &after[i..]);
        } else if let Some(after) = rest.strip_prefix("/*") {
            rest = after.find("*/").map_or("", |i| &after[i + 2..]);
        } else {
            let c = rest.chars().next().expect("non-empty");
            out.push(c);
            rest = &rest[c.len_utf8()..];
        }
    }
    out
}

/// Every `struct Name { type member; ... };` of the IDL.
fn parse_idl_structs(idl: &str) -> Layouts {
    let text = strip_comments(idl);
    let mut layouts = Layouts::new();
    for chunk in text.split("struct ").skip(1) {
        let (name, rest) = chunk.split_once('{').expect("struct body");
        let (body, _) = rest.split_once('}').expect("struct end");
        let members = body
            .split(';')
            .map(str::trim)
            .filter(|m| !m.is_empty())
            .map(|m| {
                let (ty, member) = m.rsplit_once(char::is_whitespace).expect("type and name");
                (ty.trim().to_owned(), member.to_owned())
            })
            .collect();
        let previous = layouts.insert(name.trim().to_owned(), members);
        assert!(previous.is_none(), "struct {name} declared twice");
    }
    layouts
}

/// Every `module Name { const type NAME = value; ... };` of the IDL.
fn parse_idl_constants(idl: &str) -> BTreeMap<String, Vec<(String, String, u64)>> {
    let text = strip_comments(idl);
    let mut modules = BTreeMap::new();
    for chunk in text.split("module ").skip(1) {
        let (name, rest) = chunk.split_once('{').expect("module body");
        if !rest.trim_start().starts_with("const ") {
            continue; // the outer module ptb
        }
        let (body, _) = rest.split_once('}').expect("module end");
        let consts = body
            .split(';')
            .map(str::trim)
            .filter(|c| !c.is_empty())
            .map(|c| {
                let words: Vec<&str> = c.split_whitespace().collect();
                match words.as_slice() {
                    ["const", ty, name, "=", value] => (
                        (*ty).to_owned(),
                        (*name).to_owned(),
                        value.parse().expect("integer constant"),
                    ),
                    other => panic!("unexpected constant declaration {other:?}"),
                }
            })
            .collect();
        modules.insert(name.trim().to_owned(), consts);
    }
    modules
}

/// A serde serializer that records, instead of bytes, the IDL type of every
/// value and the members of every struct.
#[derive(Default)]
struct Recorder {
    layouts: Layouts,
}

#[derive(Debug)]
struct Unsupported(String);

impl fmt::Display for Unsupported {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "not representable in the IDL: {}", self.0)
    }
}

impl std::error::Error for Unsupported {}

impl ser::Error for Unsupported {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        Self(msg.to_string())
    }
}

fn unsupported<T>(what: &str) -> Result<T, Unsupported> {
    Err(Unsupported(what.to_owned()))
}

struct StructRecorder<'a> {
    recorder: &'a mut Recorder,
    name: &'static str,
    members: Vec<(String, String)>,
}

impl ser::SerializeStruct for StructRecorder<'_> {
    type Ok = String;
    type Error = Unsupported;

    fn serialize_field<T: ?Sized + Serialize>(
        &mut self,
        key: &'static str,
        value: &T,
    ) -> Result<(), Unsupported> {
        let ty = value.serialize(&mut *self.recorder)?;
        self.members.push((ty, key.to_owned()));
        Ok(())
    }

    fn end(self) -> Result<String, Unsupported> {
        self.recorder
            .layouts
            .insert(self.name.to_owned(), self.members);
        Ok(self.name.to_owned())
    }
}

impl<'a> ser::Serializer for &'a mut Recorder {
    type Ok = String;
    type Error = Unsupported;
    type SerializeSeq = Impossible<String, Unsupported>;
    type SerializeTuple = Impossible<String, Unsupported>;
    type SerializeTupleStruct = Impossible<String, Unsupported>;
    type SerializeTupleVariant = Impossible<String, Unsupported>;
    type SerializeMap = Impossible<String, Unsupported>;
    type SerializeStruct = StructRecorder<'a>;
    type SerializeStructVariant = Impossible<String, Unsupported>;

    fn serialize_bool(self, _: bool) -> Result<String, Unsupported> {
        Ok("boolean".to_owned())
    }
    fn serialize_i8(self, _: i8) -> Result<String, Unsupported> {
        Ok("int8".to_owned())
    }
    fn serialize_i16(self, _: i16) -> Result<String, Unsupported> {
        Ok("int16".to_owned())
    }
    fn serialize_i32(self, _: i32) -> Result<String, Unsupported> {
        Ok("int32".to_owned())
    }
    fn serialize_i64(self, _: i64) -> Result<String, Unsupported> {
        Ok("int64".to_owned())
    }
    fn serialize_u8(self, _: u8) -> Result<String, Unsupported> {
        Ok("uint8".to_owned())
    }
    fn serialize_u16(self, _: u16) -> Result<String, Unsupported> {
        Ok("uint16".to_owned())
    }
    fn serialize_u32(self, _: u32) -> Result<String, Unsupported> {
        Ok("uint32".to_owned())
    }
    fn serialize_u64(self, _: u64) -> Result<String, Unsupported> {
        Ok("uint64".to_owned())
    }
    fn serialize_f32(self, _: f32) -> Result<String, Unsupported> {
        Ok("float".to_owned())
    }
    fn serialize_f64(self, _: f64) -> Result<String, Unsupported> {
        Ok("double".to_owned())
    }
    fn serialize_char(self, _: char) -> Result<String, Unsupported> {
        unsupported("char")
    }
    fn serialize_str(self, _: &str) -> Result<String, Unsupported> {
        unsupported("str")
    }
    fn serialize_bytes(self, _: &[u8]) -> Result<String, Unsupported> {
        unsupported("bytes")
    }
    fn serialize_none(self) -> Result<String, Unsupported> {
        unsupported("Option")
    }
    fn serialize_some<T: ?Sized + Serialize>(self, _: &T) -> Result<String, Unsupported> {
        unsupported("Option")
    }
    fn serialize_unit(self) -> Result<String, Unsupported> {
        unsupported("unit")
    }
    fn serialize_unit_struct(self, name: &'static str) -> Result<String, Unsupported> {
        unsupported(name)
    }
    fn serialize_unit_variant(
        self,
        name: &'static str,
        _: u32,
        _: &'static str,
    ) -> Result<String, Unsupported> {
        unsupported(name)
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(
        self,
        name: &'static str,
        _: &T,
    ) -> Result<String, Unsupported> {
        unsupported(name)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        name: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> Result<String, Unsupported> {
        unsupported(name)
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Self::SerializeSeq, Unsupported> {
        unsupported("sequence")
    }
    fn serialize_tuple(self, _: usize) -> Result<Self::SerializeTuple, Unsupported> {
        unsupported("tuple")
    }
    fn serialize_tuple_struct(
        self,
        name: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleStruct, Unsupported> {
        unsupported(name)
    }
    fn serialize_tuple_variant(
        self,
        name: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleVariant, Unsupported> {
        unsupported(name)
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, Unsupported> {
        unsupported("map")
    }
    fn serialize_struct(
        self,
        name: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStruct, Unsupported> {
        Ok(StructRecorder {
            recorder: self,
            name,
            members: Vec::new(),
        })
    }
    fn serialize_struct_variant(
        self,
        name: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStructVariant, Unsupported> {
        unsupported(name)
    }
}

/// One message of each type; the values do not matter here.
mod samples {
    use super::*;

    pub fn setpoint() -> DynoSetpoint {
        DynoSetpoint {
            header: Header::new(1, 2),
            test_time_s: 0.0,
            speed_rad_s: 0.0,
            acceleration_rad_s2: 0.0,
            hold_s: 0.0,
            mode: SetpointMode::Speed,
            run_id: 0,
        }
    }

    pub fn measurement() -> DynoMeasurement {
        DynoMeasurement {
            header: Header::new(1, 2),
            setpoint_sequence: 0,
            bed_time_s: 0.0,
            shaft_torque_nm: 0.0,
            speed_rad_s: 0.0,
            status: status::OK,
            run_id: 0,
        }
    }

    pub fn pedals() -> DriverPedals {
        DriverPedals {
            header: Header::new(1, 2),
            test_time_s: 0.0,
            accelerator: 0.0,
            brake: 0.0,
            drive_mode: DriveMode::Drive,
            run_id: 0,
        }
    }

    pub fn telemetry() -> PowertrainTelemetry {
        PowertrainTelemetry {
            header: Header::new(1, 2),
            bed_time_s: 0.0,
            present: 0,
            storage_soc: 0.0,
            storage_voltage_v: 0.0,
            storage_current_a: 0.0,
            storage_energy_j: 0.0,
            engine_speed_rad_s: 0.0,
            engine_torque_nm: 0.0,
            emachine_speed_rad_s: 0.0,
            emachine_torque_nm: 0.0,
            gear: 0,
            shifting: false,
            run_id: 0,
        }
    }

    pub fn state() -> DaemonState {
        DaemonState::empty(Header::new(1, 2), RunPhase::Running, 0)
    }

    pub fn view() -> DaemonView {
        DaemonView::empty(Header::new(1, 2), RunPhase::Running, 0)
    }

    pub fn loop_statistics() -> LoopStatistics {
        LoopStatistics {
            header: Header::new(1, 2),
            test_time_s: 0.0,
            rate_hz: 1000.0,
            steps: 0,
            missed_deadlines: 0,
            jitter_us: Percentiles::default(),
            compute_us: Percentiles::default(),
            measurement_age_us: Percentiles::default(),
            rtt_us: Percentiles::default(),
            run_id: 0,
        }
    }
}
