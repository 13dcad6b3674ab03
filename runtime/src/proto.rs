//! Protobuf for the logs: the `advice.*` message schemas (one table, from which the
//! `FileDescriptorSet` every file carries and the `.proto` text are built), a small encoder
//! for the writers, and a decoder driven by the schema found in a file (any protobuf channel,
//! Foxglove's too, decodes to JSON values by field name).
//!
//! Joint and TCP state is stored as `float`: the simulator computes in f32 (its `q` and `dq`
//! are exact), and f32 resolves 2.4e-7 rad at 2.9 rad and 6e-8 m at 0.5 m, far below what the
//! arm's encoders and its repeatability (0.1 mm) resolve. Times, commands, transitions and
//! everything the learner reads back are `double`.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use prost::Message as _;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};
use serde_json::Value;

/// A field's type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ty {
    /// `double`.
    F64,
    /// `float` (written from f64, rounded to nearest).
    F32,
    /// `uint64`.
    U64,
    /// `bool`.
    Bool,
    /// `string`.
    Str,
    /// Another `advice` message.
    Msg(&'static str),
}

/// How often a field occurs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Card {
    /// Exactly one (absent reads as zero).
    One,
    /// proto3 `optional`: absent reads as null.
    Opt,
    /// `repeated` (numbers packed).
    Rep,
}

/// One field.
#[derive(Debug, Clone, Copy)]
pub struct Field {
    /// Its name (also the JSON key the reader gives).
    pub name: &'static str,
    /// Its number on the wire.
    pub tag: u32,
    /// Its type.
    pub ty: Ty,
    /// Its cardinality.
    pub card: Card,
}

/// One message of the `advice` package.
#[derive(Debug, Clone, Copy)]
pub struct MessageDef {
    /// Its name within the package.
    pub name: &'static str,
    /// Its fields.
    pub fields: &'static [Field],
}

const fn f(name: &'static str, tag: u32, ty: Ty, card: Card) -> Field {
    Field {
        name,
        tag,
        ty,
        card,
    }
}

use Card::{One, Opt, Rep};
use Ty::{Bool, F32, F64, Msg, Str, U64};

/// Field numbers of `advice.RobotState`.
pub mod state {
    pub const TICK: u32 = 1;
    pub const TIME: u32 = 2;
    pub const Q: u32 = 3;
    pub const DQ: u32 = 4;
    pub const TAU: u32 = 5;
    pub const Q_D: u32 = 6;
    pub const EE_POSITION: u32 = 7;
    pub const EE_ORIENTATION: u32 = 8;
    pub const EE_VELOCITY: u32 = 9;
    pub const GRIPPER_WIDTH: u32 = 10;
}

/// Every `advice` message, in the order the `.proto` lists them.
pub const MESSAGES: &[MessageDef] = &[
    MessageDef {
        name: "RobotState",
        fields: &[
            f("tick", state::TICK, U64, One),
            f("time", state::TIME, F64, One),
            f("q", state::Q, F32, Rep),
            f("dq", state::DQ, F32, Rep),
            f("tau", state::TAU, F32, Rep),
            f("q_d", state::Q_D, F32, Rep),
            f("ee_position", state::EE_POSITION, F32, Rep),
            f("ee_orientation", state::EE_ORIENTATION, F32, Rep),
            f("ee_velocity", state::EE_VELOCITY, F32, Rep),
            f("gripper_width", state::GRIPPER_WIDTH, F32, One),
        ],
    },
    MessageDef {
        name: "Command",
        fields: &[
            f("time", 1, F64, One),
            f("desired", 2, F64, Rep),
            f("filtered", 3, F64, Rep),
        ],
    },
    MessageDef {
        name: "Transition",
        fields: &[
            f("seq", 1, U64, One),
            f("episode", 2, U64, One),
            f("step", 3, U64, One),
            f("policy_version", 4, U64, One),
            f("obs", 5, F64, Rep),
            f("action", 6, F64, Rep),
            f("reward", 7, F64, One),
            f("next_obs", 8, F64, Rep),
            f("done", 9, Bool, One),
            f("success", 10, Bool, One),
            f("actor", 11, U64, One),
        ],
    },
    MessageDef {
        name: "EpisodeRecord",
        fields: &[
            f("seq", 1, U64, One),
            f("episode", 2, U64, One),
            f("return", 3, F64, One),
            f("success", 4, Bool, One),
            f("length", 5, U64, One),
            f("first_success", 6, U64, Opt),
            f("policy_version", 7, U64, One),
            f("start", 8, F64, One),
            f("noise", 9, U64, Rep),
            f("actor", 10, U64, One),
        ],
    },
    MessageDef {
        name: "PolicyEvent",
        fields: &[
            f("version", 1, U64, One),
            f("accepted", 2, Bool, One),
            f("reason", 3, Str, One),
        ],
    },
    MessageDef {
        name: "LoopWindow",
        fields: &[
            f("ticks", 1, U64, One),
            f("missed", 2, U64, One),
            f("jitter_p99_us", 3, F64, One),
            f("jitter_p999_us", 4, F64, One),
            f("jitter_max_us", 5, F64, One),
            f("compute_p99_us", 6, F64, One),
        ],
    },
    MessageDef {
        name: "LoopTiming",
        fields: &[
            f("ticks", 1, U64, One),
            f("missed", 2, U64, One),
            f("jitter_p50_us", 3, F64, One),
            f("jitter_p99_us", 4, F64, One),
            f("jitter_max_us", 5, F64, One),
            f("compute_p50_us", 6, F64, One),
            f("compute_p99_us", 7, F64, One),
            f("worst_consecutive_missed", 8, U64, One),
            f("log_dropped", 9, U64, One),
            f("window", 10, Msg("LoopWindow"), One),
        ],
    },
    MessageDef {
        name: "Evaluation",
        fields: &[
            f("train_episodes", 1, U64, One),
            f("env_steps", 2, U64, One),
            f("policy_version", 3, U64, One),
            f("episodes", 4, U64, One),
            f("success_rate", 5, F64, One),
            f("return_mean", 6, F64, One),
            f("return_std", 7, F64, One),
            f("returns", 8, F64, Rep),
        ],
    },
    MessageDef {
        name: "DemoStep",
        fields: &[
            f("episode", 1, U64, One),
            f("step", 2, U64, One),
            f("time", 3, F64, One),
            f("obs", 4, F64, Rep),
            f("action", 5, F64, Rep),
            f("reward", 6, F64, One),
            f("next_obs", 7, F64, Rep),
            f("done", 8, Bool, One),
            f("success", 9, Bool, One),
        ],
    },
    MessageDef {
        name: "Episode",
        fields: &[
            f("episode", 1, U64, One),
            f("return", 2, F64, One),
            f("success", 3, Bool, One),
            f("length", 4, U64, One),
            f("first_success", 5, U64, Opt),
        ],
    },
    MessageDef {
        name: "ActorCount",
        fields: &[
            f("actor", 1, U64, One),
            f("received", 2, U64, One),
            f("missed", 3, U64, One),
        ],
    },
    MessageDef {
        name: "LearnCharts",
        fields: &[
            f("return", 1, F64, One),
            f("success", 2, Bool, One),
            f("q_mean", 3, F64, One),
            f("phi_mean", 4, F64, One),
            f("shaping_mean", 5, F64, One),
            f("updates", 6, U64, One),
            f("updates_skipped", 7, U64, One),
            f("gail_reward_mean", 8, F64, Opt),
            f("updates_per_s", 9, F64, One),
            f("replay", 10, U64, One),
            f("policy_version", 11, U64, One),
            f("transitions_missed", 12, U64, One),
            f("actor", 13, U64, One),
            f("actors", 14, U64, One),
            f("transitions_by_actor", 15, Msg("ActorCount"), Rep),
            f("transitions_refused", 16, U64, One),
        ],
    },
    MessageDef {
        name: "LearnLosses",
        fields: &[
            f("critic", 1, F64, One),
            f("actor", 2, F64, One),
            f("discriminator", 3, F64, Opt),
        ],
    },
    MessageDef {
        name: "LearnMetrics",
        fields: &[
            f("episode", 1, U64, One),
            f("charts", 2, Msg("LearnCharts"), One),
            f("losses", 3, Msg("LearnLosses"), One),
        ],
    },
];

/// The package of the `advice` messages.
pub const PACKAGE: &str = "advice";

/// The `advice.proto` file's descriptor.
fn file_descriptor() -> FileDescriptorProto {
    let message_type = MESSAGES
        .iter()
        .map(|m| {
            let mut oneofs = Vec::new();
            let field = m
                .fields
                .iter()
                .map(|fd| {
                    let (ty, type_name) = match fd.ty {
                        F64 => (Type::Double, None),
                        F32 => (Type::Float, None),
                        U64 => (Type::Uint64, None),
                        Bool => (Type::Bool, None),
                        Str => (Type::String, None),
                        Msg(name) => (Type::Message, Some(format!(".{PACKAGE}.{name}"))),
                    };
                    let mut p = FieldDescriptorProto {
                        name: Some(fd.name.into()),
                        number: Some(fd.tag as i32),
                        label: Some(if fd.card == Rep {
                            Label::Repeated
                        } else {
                            Label::Optional
                        } as i32),
                        r#type: Some(ty as i32),
                        type_name,
                        json_name: Some(fd.name.into()),
                        ..Default::default()
                    };
                    if fd.card == Opt {
                        // proto3 `optional`: a synthetic one-field oneof.
                        p.oneof_index = Some(oneofs.len() as i32);
                        p.proto3_optional = Some(true);
                        oneofs.push(prost_types::OneofDescriptorProto {
                            name: Some(format!("_{}", fd.name)),
                            options: None,
                        });
                    }
                    p
                })
                .collect();
            DescriptorProto {
                name: Some(m.name.into()),
                field,
                oneof_decl: oneofs,
                ..Default::default()
            }
        })
        .collect();
    FileDescriptorProto {
        name: Some("advice.proto".into()),
        package: Some(PACKAGE.into()),
        message_type,
        syntax: Some("proto3".into()),
        ..Default::default()
    }
}

/// The schema data of an `advice` message: a `FileDescriptorSet` holding `advice.proto`.
pub fn descriptor_set() -> Vec<u8> {
    FileDescriptorSet {
        file: vec![file_descriptor()],
    }
    .encode_to_vec()
}

/// The `.proto` source of the `advice` messages (docs/logs.md and `runtime/proto/advice.proto`
/// show it; a test keeps the file equal to it).
pub fn proto_text() -> String {
    let mut out = format!(
        "// The advice log messages (generated from runtime/src/log/proto.rs; a test keeps them equal).\nsyntax = \"proto3\";\n\npackage {PACKAGE};\n"
    );
    for m in MESSAGES {
        out.push_str(&format!("\nmessage {} {{\n", m.name));
        for fd in m.fields {
            let ty = match fd.ty {
                F64 => "double",
                F32 => "float",
                U64 => "uint64",
                Bool => "bool",
                Str => "string",
                Msg(name) => name,
            };
            let label = match fd.card {
                One => "",
                Opt => "optional ",
                Rep => "repeated ",
            };
            out.push_str(&format!("  {label}{ty} {} = {};\n", fd.name, fd.tag));
        }
        out.push_str("}\n");
    }
    out
}

/// Appends protobuf fields to a buffer.
pub struct Enc<'a>(pub &'a mut Vec<u8>);

impl Enc<'_> {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }

    fn key(&mut self, tag: u32, wire: u32) {
        self.varint(u64::from(tag << 3 | wire));
    }

    /// A `uint64`.
    pub fn u64(&mut self, tag: u32, v: u64) -> &mut Self {
        self.key(tag, 0);
        self.varint(v);
        self
    }

    /// A `bool`.
    pub fn bool(&mut self, tag: u32, v: bool) -> &mut Self {
        self.u64(tag, u64::from(v))
    }

    /// A `double`.
    pub fn f64(&mut self, tag: u32, v: f64) -> &mut Self {
        self.key(tag, 1);
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A `float`.
    pub fn f32(&mut self, tag: u32, v: f64) -> &mut Self {
        self.key(tag, 5);
        self.0.extend_from_slice(&(v as f32).to_le_bytes());
        self
    }

    /// A `string`.
    pub fn str(&mut self, tag: u32, v: &str) -> &mut Self {
        self.key(tag, 2);
        self.varint(v.len() as u64);
        self.0.extend_from_slice(v.as_bytes());
        self
    }

    /// A packed `repeated double`.
    pub fn f64s(&mut self, tag: u32, v: &[f64]) -> &mut Self {
        self.key(tag, 2);
        self.varint(8 * v.len() as u64);
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
        self
    }

    /// A packed `repeated float`.
    pub fn f32s(&mut self, tag: u32, v: &[f64]) -> &mut Self {
        self.key(tag, 2);
        self.varint(4 * v.len() as u64);
        for x in v {
            self.0.extend_from_slice(&(*x as f32).to_le_bytes());
        }
        self
    }

    /// A packed `repeated uint64`.
    pub fn u64s(&mut self, tag: u32, v: &[u64]) -> &mut Self {
        let mut body = Vec::with_capacity(10 * v.len());
        for &x in v {
            Enc(&mut body).varint(x);
        }
        self.key(tag, 2);
        self.varint(body.len() as u64);
        self.0.extend_from_slice(&body);
        self
    }

    /// A nested message, its fields written by `body`.
    pub fn msg(&mut self, tag: u32, body: impl FnOnce(&mut Enc<'_>)) -> &mut Self {
        let mut inner = Vec::new();
        body(&mut Enc(&mut inner));
        self.key(tag, 2);
        self.varint(inner.len() as u64);
        self.0.extend_from_slice(&inner);
        self
    }
}

/// Decodes the messages of one schema found in a file to JSON values (field names as keys;
/// absent fields as their defaults, absent `optional` ones and messages as null; NaN and
/// infinities as null).
#[derive(Debug, Clone)]
pub struct Decoder {
    messages: Arc<HashMap<String, DescriptorProto>>,
    root: String,
}

impl Decoder {
    /// A decoder of `schema_name` (a full message name, `advice.RobotState`) from the schema's
    /// `FileDescriptorSet` bytes.
    pub fn new(schema_name: &str, data: &[u8]) -> Result<Self, String> {
        let set = FileDescriptorSet::decode(data).map_err(|e| {
            format!("schema `{schema_name}`: not a protobuf FileDescriptorSet: {e}")
        })?;
        let mut messages = HashMap::new();
        fn add(prefix: &str, m: &DescriptorProto, out: &mut HashMap<String, DescriptorProto>) {
            let name = format!("{prefix}.{}", m.name());
            for nested in &m.nested_type {
                add(&name, nested, out);
            }
            out.insert(name, m.clone());
        }
        for file in &set.file {
            let prefix = if file.package().is_empty() {
                String::new()
            } else {
                format!(".{}", file.package())
            };
            for m in &file.message_type {
                add(&prefix, m, &mut messages);
            }
        }
        let root = format!(".{schema_name}");
        if !messages.contains_key(&root) {
            return Err(format!(
                "schema `{schema_name}`: its FileDescriptorSet does not define that message"
            ));
        }
        Ok(Self {
            messages: Arc::new(messages),
            root,
        })
    }

    /// Decodes one message.
    pub fn decode(&self, bytes: &[u8]) -> Result<Value, String> {
        self.message(&self.root, bytes, 0)
    }

    fn message(&self, name: &str, mut bytes: &[u8], depth: usize) -> Result<Value, String> {
        if depth > 32 {
            return Err("messages nested deeper than 32".into());
        }
        let m = self
            .messages
            .get(name)
            .ok_or_else(|| format!("the schema does not define `{name}`"))?;
        let mut out = serde_json::Map::new();
        for fd in &m.field {
            let repeated = fd.label() == Label::Repeated;
            let value = if repeated {
                Value::Array(Vec::new())
            } else if fd.proto3_optional() || fd.r#type() == Type::Message {
                Value::Null
            } else {
                default_of(fd.r#type())
            };
            out.insert(fd.name().to_string(), value);
        }
        while !bytes.is_empty() {
            let key = varint(&mut bytes)?;
            let (tag, wire) = ((key >> 3) as i32, (key & 7) as u8);
            let fd = m.field.iter().find(|fd| fd.number() == tag);
            let Some(fd) = fd else {
                skip(&mut bytes, wire)?;
                continue;
            };
            let ty = fd.r#type();
            let values = if wire == 2 && packable(ty) {
                // A packed run of scalars.
                let len = varint(&mut bytes)? as usize;
                let mut body = take(&mut bytes, len)?;
                let mut values = Vec::new();
                while !body.is_empty() {
                    values.push(scalar(ty, &mut body)?);
                }
                values
            } else if wire == 2 {
                let len = varint(&mut bytes)? as usize;
                let body = take(&mut bytes, len)?;
                vec![match ty {
                    Type::String => Value::String(
                        std::str::from_utf8(body)
                            .map_err(|_| format!("field `{}`: not UTF-8", fd.name()))?
                            .to_string(),
                    ),
                    Type::Bytes => Value::Array(body.iter().map(|&b| Value::from(b)).collect()),
                    Type::Message => self.message(fd.type_name(), body, depth + 1)?,
                    _ => {
                        return Err(format!(
                            "field `{}`: unexpected length-delimited",
                            fd.name()
                        ));
                    }
                }]
            } else {
                if wire != wire_of(ty) {
                    return Err(format!(
                        "field `{}`: wire type {wire}, the schema says {:?}",
                        fd.name(),
                        ty
                    ));
                }
                vec![scalar(ty, &mut bytes)?]
            };
            let slot = out.get_mut(fd.name()).expect("inserted above");
            match slot {
                Value::Array(a) if fd.label() == Label::Repeated => a.extend(values),
                _ => {
                    if let Some(v) = values.into_iter().next_back() {
                        *slot = v;
                    }
                }
            }
        }
        Ok(Value::Object(out))
    }
}

fn default_of(ty: Type) -> Value {
    match ty {
        Type::Double | Type::Float => Value::from(0.0),
        Type::Bool => Value::Bool(false),
        Type::String => Value::String(String::new()),
        Type::Bytes => Value::Array(Vec::new()),
        _ => Value::from(0),
    }
}

fn packable(ty: Type) -> bool {
    !matches!(ty, Type::String | Type::Bytes | Type::Message | Type::Group)
}

fn wire_of(ty: Type) -> u8 {
    match ty {
        Type::Double | Type::Fixed64 | Type::Sfixed64 => 1,
        Type::Float | Type::Fixed32 | Type::Sfixed32 => 5,
        Type::String | Type::Bytes | Type::Message => 2,
        _ => 0,
    }
}

fn take<'a>(bytes: &mut &'a [u8], n: usize) -> Result<&'a [u8], String> {
    if bytes.len() < n {
        return Err(format!("truncated: {n} bytes wanted, {} left", bytes.len()));
    }
    let (head, tail) = bytes.split_at(n);
    *bytes = tail;
    Ok(head)
}

fn varint(bytes: &mut &[u8]) -> Result<u64, String> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let b = *take(bytes, 1)?.first().expect("one byte");
        v |= u64::from(b & 0x7f) << shift;
        if b < 0x80 {
            return Ok(v);
        }
    }
    Err("a varint longer than 10 bytes".into())
}

fn skip(bytes: &mut &[u8], wire: u8) -> Result<(), String> {
    match wire {
        0 => varint(bytes).map(drop),
        1 => take(bytes, 8).map(drop),
        5 => take(bytes, 4).map(drop),
        2 => {
            let n = varint(bytes)? as usize;
            take(bytes, n).map(drop)
        }
        _ => Err(format!("unknown wire type {wire}")),
    }
}

fn scalar(ty: Type, bytes: &mut &[u8]) -> Result<Value, String> {
    let fixed8 = |b: &mut &[u8]| -> Result<[u8; 8], String> {
        Ok(take(b, 8)?.try_into().expect("eight bytes"))
    };
    let fixed4 = |b: &mut &[u8]| -> Result<[u8; 4], String> {
        Ok(take(b, 4)?.try_into().expect("four bytes"))
    };
    Ok(match ty {
        Type::Double => Value::from(f64::from_le_bytes(fixed8(bytes)?)),
        Type::Float => Value::from(f64::from(f32::from_le_bytes(fixed4(bytes)?))),
        Type::Fixed64 => Value::from(u64::from_le_bytes(fixed8(bytes)?)),
        Type::Sfixed64 => Value::from(i64::from_le_bytes(fixed8(bytes)?)),
        Type::Fixed32 => Value::from(u32::from_le_bytes(fixed4(bytes)?)),
        Type::Sfixed32 => Value::from(i32::from_le_bytes(fixed4(bytes)?)),
        Type::Bool => Value::Bool(varint(bytes)? != 0),
        Type::Uint64 | Type::Uint32 => Value::from(varint(bytes)?),
        Type::Int64 | Type::Int32 | Type::Enum => Value::from(varint(bytes)? as i64),
        Type::Sint64 | Type::Sint32 => {
            let v = varint(bytes)?;
            Value::from(((v >> 1) as i64) ^ -((v & 1) as i64))
        }
        other => return Err(format!("{other:?} is not a scalar")),
    })
}

/// Adds a channel per (topic, `advice` message name) to `writer`, with the message's schema;
/// returns the channel ids by topic.
pub fn add_channels<W: std::io::Write + std::io::Seek>(
    writer: &mut mcap::Writer<W>,
    topics: &[(&'static str, &'static str)],
) -> Result<BTreeMap<&'static str, u16>, mcap::McapError> {
    let advice = descriptor_set();
    let mut channels = BTreeMap::new();
    for (topic, name) in topics {
        let id = writer.add_schema(&format!("{}.{name}", PACKAGE), "protobuf", &advice)?;
        channels.insert(
            *topic,
            writer.add_channel(id, topic, "protobuf", &BTreeMap::new())?,
        );
    }
    Ok(channels)
}

/// Decodes one channel's messages to JSON values: protobuf against the schema in the file, or
/// JSON (a log written before the protobuf encoding, and `/robot_description`).
#[derive(Debug, Clone)]
pub enum MessageDecoder {
    /// `json` messages.
    Json,
    /// `protobuf` messages.
    Protobuf(Decoder),
}

impl MessageDecoder {
    /// The decoder of `channel`'s messages.
    pub fn of(channel: &mcap::Channel<'_>) -> Result<Self, String> {
        match channel.message_encoding.as_str() {
            "json" => Ok(Self::Json),
            "protobuf" => {
                let schema = channel.schema.as_ref().ok_or_else(|| {
                    format!("channel {}: protobuf without a schema", channel.topic)
                })?;
                Decoder::new(&schema.name, &schema.data)
                    .map(Self::Protobuf)
                    .map_err(|e| format!("channel {}: {e}", channel.topic))
            }
            other => Err(format!(
                "channel {}: message encoding `{other}` is not one advice reads (json, protobuf)",
                channel.topic
            )),
        }
    }

    /// Decodes one message.
    pub fn decode(&self, data: &[u8]) -> Result<serde_json::Value, String> {
        match self {
            Self::Json => serde_json::from_slice(data).map_err(|e| e.to_string()),
            Self::Protobuf(d) => d.decode(data),
        }
    }
}

/// The decoders of a file's channels, each built from its schema the first time it is asked.
#[derive(Debug, Default)]
pub struct Decoders(BTreeMap<u16, MessageDecoder>);

impl Decoders {
    /// The decoder of `channel`'s messages (an error if its schema is unusable).
    pub fn of(&mut self, channel: &mcap::Channel<'_>) -> Result<&MessageDecoder, String> {
        Ok(match self.0.entry(channel.id) {
            std::collections::btree_map::Entry::Occupied(d) => d.into_mut(),
            std::collections::btree_map::Entry::Vacant(slot) => {
                slot.insert(MessageDecoder::of(channel)?)
            }
        })
    }
}

/// A foxglove message's schema name and data, for the writers.
pub fn foxglove_schema<T: foxglove::Encode>() -> (String, Vec<u8>) {
    let s = T::get_schema().expect("foxglove messages have schemas");
    (s.name, s.data.into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decoder(name: &str) -> Decoder {
        Decoder::new(&format!("advice.{name}"), &descriptor_set()).unwrap()
    }

    #[test]
    fn what_the_encoder_writes_the_schema_decodes() {
        let mut buf = Vec::new();
        Enc(&mut buf)
            .u64(state::TICK, 1234)
            .f64(state::TIME, 1.234)
            .f32s(state::Q, &[0.5, -2.75, 1e-3])
            .f32(state::GRIPPER_WIDTH, 0.04);
        let v = decoder("RobotState").decode(&buf).unwrap();
        assert_eq!(v["tick"], 1234);
        assert_eq!(v["time"], 1.234);
        assert_eq!(v["q"][1], -2.75);
        assert_eq!(v["q"][2].as_f64().unwrap(), f64::from(1e-3f32));
        assert_eq!(v["gripper_width"].as_f64().unwrap(), f64::from(0.04f32));
        // Fields not written read as their defaults.
        assert_eq!(v["dq"], serde_json::json!([]));
    }

    #[test]
    fn optional_and_nested_fields_and_non_finite_numbers() {
        let mut buf = Vec::new();
        Enc(&mut buf).u64(1, 7).msg(2, |c| {
            c.f64(1, f64::NAN).bool(2, true).msg(15, |a| {
                a.u64(1, 3).u64(2, 10);
            });
        });
        let v = decoder("LearnMetrics").decode(&buf).unwrap();
        assert_eq!(v["episode"], 7);
        assert!(v["charts"]["return"].is_null(), "NaN reads as null");
        assert_eq!(v["charts"]["success"], true);
        assert!(v["charts"]["gail_reward_mean"].is_null());
        assert_eq!(v["charts"]["transitions_by_actor"][0]["received"], 10);
        assert!(v["losses"].is_null());
        let mut buf = Vec::new();
        Enc(&mut buf).u64(6, 0).u64s(9, &[1, u64::MAX]);
        let v = decoder("EpisodeRecord").decode(&buf).unwrap();
        assert_eq!(v["first_success"], 0, "present optional zero");
        assert_eq!(v["noise"][1], u64::MAX);
    }

    #[test]
    fn malformed_bytes_and_schemas_are_refused_with_a_reason() {
        let d = decoder("RobotState");
        // Field 3 says 40 bytes follow, 2 do.
        let e = d.decode(&[0x1a, 40, 0, 0]).unwrap_err();
        assert!(e.contains("truncated"), "{e}");
        // Field 1 as a fixed64 where the schema says a varint.
        let e = d.decode(&[0x09, 0, 0, 0, 0, 0, 0, 0, 0]).unwrap_err();
        assert!(e.contains("wire type"), "{e}");
        let e = Decoder::new("advice.Nope", &descriptor_set()).unwrap_err();
        assert!(e.contains("does not define"), "{e}");
        assert!(Decoder::new("advice.RobotState", b"\xff\xff").is_err());
    }

    #[test]
    fn foxglove_schemas_decode_their_own_messages() {
        use foxglove::Encode;
        use foxglove::messages::{FrameTransform, FrameTransforms, Quaternion, Vector3};
        let msg = FrameTransforms {
            transforms: vec![FrameTransform {
                timestamp: Some(foxglove::messages::Timestamp::new(3, 500)),
                parent_frame_id: "a".into(),
                child_frame_id: "b".into(),
                translation: Some(Vector3 {
                    x: 0.25,
                    y: 0.0,
                    z: 1.0,
                }),
                rotation: Some(Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                }),
            }],
        };
        let mut buf = Vec::new();
        Encode::encode(&msg, &mut buf).unwrap();
        let (name, data) = foxglove_schema::<FrameTransforms>();
        assert_eq!(name, "foxglove.FrameTransforms");
        let v = Decoder::new(&name, &data).unwrap().decode(&buf).unwrap();
        let t = &v["transforms"][0];
        assert_eq!(t["child_frame_id"], "b");
        assert_eq!(t["translation"]["x"], 0.25);
        assert_eq!(t["rotation"]["w"], 1.0);
        assert_eq!(t["timestamp"]["seconds"], 3);
        assert_eq!(t["timestamp"]["nanos"], 500);
    }

    #[test]
    fn the_committed_proto_file_is_the_schema() {
        // The checkout the test runs in (a shared target directory can hold a binary built
        // in another).
        let path = std::env::var_os("CARGO_MANIFEST_DIR")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|| env!("CARGO_MANIFEST_DIR").into())
            .join("proto/advice.proto");
        let committed = std::fs::read_to_string(&path).unwrap_or_default();
        if committed != proto_text() && std::env::var_os("ADVICE_WRITE_PROTO").is_some() {
            std::fs::write(&path, proto_text()).unwrap();
            return;
        }
        assert_eq!(
            committed,
            proto_text(),
            "runtime/proto/advice.proto differs from the schema table (ADVICE_WRITE_PROTO=1 rewrites it)"
        );
    }
}
