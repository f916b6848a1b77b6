//! The recorder's core: samples in, MCAP records out, no network and no clock (the receive
//! time is passed in), so its tests write to memory and read the file back.
//!
//! The layout follows the MCAP specification (<https://mcap.dev/spec>) and its registry
//! (<https://mcap.dev/spec/registry>):
//! - one **channel** per Zenoh key, its topic the key relative to the namespace (`plant/state`),
//!   message encoding `cbor` (the payload exactly as published), channel metadata the full
//!   `zenoh_key` and the Zenoh `encoding` string;
//! - one **schema** per message type, named as on the wire (`beamflow/JointState/v1`), encoding
//!   `jsonschema`: the JSON Schema of the Rust type with its field documentation
//!   (`beamflow_messages::json_schema`). CBOR has JSON's data model, so the schema describes the
//!   decoded payload; a byte string (`OccupancyGrid::data`) is described as an array of bytes;
//! - per message, `log_time` the wall time it was received (ns since the Unix epoch) and
//!   `publish_time` the header's simulated `stamp_ns` (the log time when the payload has none);
//!   `sequence` counts from 1 per channel;
//! - a `beamflow` metadata record (namespace, time mode) and the dataflow file as an
//!   attachment, so a recording says what produced it.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use beamflow_messages::{header_stamp_ns, json_schema, schema_of_encoding};
use serde::Serialize;

/// One key's channel and what went through it.
#[derive(Debug, Clone)]
struct Channel {
    id: u16,
    schema: String,
    recorded: u64,
}

/// What a key recorded, against what its publisher says it published.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct KeyCount {
    /// The schema on the wire.
    pub schema: String,
    /// Messages written.
    pub recorded: u64,
    /// The publisher's count (`NodeStats`), when one is known.
    pub published: Option<u64>,
}

/// The recorder: an MCAP writer and a channel per key.
pub struct Recorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    namespace: String,
    channels: BTreeMap<String, Channel>,
    schemas: BTreeMap<String, u16>,
    /// Messages written.
    pub messages: u64,
    /// Samples with no `application/cbor;beamflow/…` encoding, recorded with an empty schema.
    pub unknown_schema: u64,
}

/// How the chunks are compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// Zstandard (MCAP's default).
    Zstd,
    /// LZ4 frames.
    Lz4,
    /// None.
    None,
}

impl<W: Write + Seek> Recorder<W> {
    /// A recording of `namespace` into `w`.
    pub fn new(w: W, namespace: &str, compression: Compression) -> anyhow::Result<Self> {
        let compression = match compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        };
        let writer = mcap::WriteOptions::new()
            .compression(compression)
            .profile("")
            .library(concat!(
                "beamflow-mcap-recorder ",
                env!("CARGO_PKG_VERSION")
            ))
            .create(w)?;
        Ok(Self {
            writer,
            namespace: namespace.to_owned(),
            channels: BTreeMap::new(),
            schemas: BTreeMap::new(),
            messages: 0,
            unknown_schema: 0,
        })
    }

    /// A metadata record named `name`.
    pub fn metadata(&mut self, name: &str, fields: BTreeMap<String, String>) -> anyhow::Result<()> {
        self.writer.write_metadata(&mcap::records::Metadata {
            name: name.to_owned(),
            metadata: fields,
        })?;
        Ok(())
    }

    /// An attachment (a file that produced the recording).
    pub fn attach(
        &mut self,
        name: &str,
        media_type: &str,
        data: &[u8],
        now_ns: u64,
    ) -> anyhow::Result<()> {
        self.writer.attach(&mcap::Attachment {
            log_time: now_ns,
            create_time: now_ns,
            name: name.to_owned(),
            media_type: media_type.to_owned(),
            data: std::borrow::Cow::Borrowed(data),
        })?;
        Ok(())
    }

    /// One sample of `key` (full Zenoh key), with its Zenoh encoding string, received at
    /// `log_time_ns`.
    pub fn record(
        &mut self,
        key: &str,
        encoding: &str,
        payload: &[u8],
        log_time_ns: u64,
    ) -> anyhow::Result<()> {
        let channel = match self.channels.get_mut(key) {
            Some(c) => c,
            None => {
                let schema = schema_of_encoding(encoding).unwrap_or("").to_owned();
                let schema_id = self.schema_id(&schema)?;
                let topic = key
                    .strip_prefix(&self.namespace)
                    .and_then(|k| k.strip_prefix('/'))
                    .unwrap_or(key);
                let meta = BTreeMap::from([
                    ("zenoh_key".to_owned(), key.to_owned()),
                    ("encoding".to_owned(), encoding.to_owned()),
                ]);
                let id = self.writer.add_channel(schema_id, topic, "cbor", &meta)?;
                self.channels.entry(key.to_owned()).or_insert(Channel {
                    id,
                    schema,
                    recorded: 0,
                })
            }
        };
        if channel.schema.is_empty() {
            self.unknown_schema += 1;
        }
        channel.recorded += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channel.id,
            sequence: channel.recorded.min(u32::MAX as u64) as u32,
            log_time: log_time_ns,
            publish_time: header_stamp_ns(payload).unwrap_or(log_time_ns),
        };
        self.writer.write_to_known_channel(&header, payload)?;
        self.messages += 1;
        Ok(())
    }

    fn schema_id(&mut self, schema: &str) -> anyhow::Result<u16> {
        if schema.is_empty() {
            return Ok(0);
        }
        if let Some(&id) = self.schemas.get(schema) {
            return Ok(id);
        }
        // A schema this build does not know (a newer node, a Python one) is still named.
        let data = json_schema(schema).unwrap_or_else(|| "{}".to_owned());
        let id = self
            .writer
            .add_schema(schema, "jsonschema", data.as_bytes())?;
        self.schemas.insert(schema.to_owned(), id);
        Ok(id)
    }

    /// Per key (full Zenoh key): its schema and count, with `published` from `published`.
    pub fn counts(&self, published: &BTreeMap<String, u64>) -> BTreeMap<String, KeyCount> {
        self.channels
            .iter()
            .map(|(k, c)| {
                let count = KeyCount {
                    schema: c.schema.clone(),
                    recorded: c.recorded,
                    published: published.get(k).copied(),
                };
                (k.clone(), count)
            })
            .collect()
    }

    /// Writes the summary and index sections and the footer; the file is complete.
    pub fn finish(mut self) -> anyhow::Result<W> {
        self.writer.finish()?;
        Ok(self.writer.into_inner())
    }
}

#[cfg(test)]
mod tests;
