//! beamflow wire types: the messages every node exchanges, their CBOR codec and schema names.
//!
//! Each sample on the wire is one CBOR map whose keys are the struct's field names (serde's
//! default), so any CBOR library reads it without this crate. Every publication carries the Zenoh
//! encoding `application/cbor;beamflow/<Type>/v<N>`; [`decode`] checks that schema, the CBOR and
//! the values (no NaN where a number must be finite), and reports a typed [`DecodeError`].
//!
//! Units are SI and frames right-handed, as in ROS REP-103. This crate knows nothing of Zenoh or
//! Rerun.
//!
//! Evolution: adding a field with `#[serde(default)]` is backward compatible (old readers ignore
//! unknown keys, new readers default missing ones); anything else bumps the version in the schema.

#![warn(missing_docs)]

mod codec;
mod schema;
mod types;

pub use codec::{
    DecodeError, EncodeError, Invalid, MEDIA_TYPE, Message, decode, decode_value, encode,
    encode_into, header_stamp_ns, schema_of_encoding,
};
pub use schema::json_schema;
pub use types::*;
