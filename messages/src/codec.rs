//! CBOR encoding and checked decoding of [`Message`]s.

use serde::{Serialize, de::DeserializeOwned};

/// Media type of every beamflow publication (the part of the Zenoh encoding before `;`).
pub const MEDIA_TYPE: &str = "application/cbor";

/// A wire type: serde-serialisable, with a schema name and a value check.
pub trait Message: Serialize + DeserializeOwned + Clone + Send + 'static {
    /// Type name, e.g. `JointState`.
    const TYPE: &'static str;
    /// Schema name carried in the Zenoh encoding, e.g. `beamflow/JointState/v1`.
    const SCHEMA: &'static str;

    /// The common header.
    fn header(&self) -> &crate::Header;

    /// Mutable access to the header (publishers stamp `seq`).
    fn header_mut(&mut self) -> &mut crate::Header;

    /// Checks values that CBOR cannot constrain (finite numbers, matching lengths).
    fn check(&self) -> Result<(), Invalid> {
        Ok(())
    }
}

/// A value that decoded but is not acceptable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("field `{field}`: {reason}")]
pub struct Invalid {
    /// Field path, e.g. `position[3]`.
    pub field: String,
    /// What is wrong with it.
    pub reason: String,
}

impl Invalid {
    /// A new invalid-field error.
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// Why a sample was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// The sample's encoding names another schema (or none).
    #[error("expected schema `{expected}`, got `{got}`")]
    WrongSchema {
        /// The schema this receiver wants.
        expected: &'static str,
        /// The encoding the sample carried.
        got: String,
    },
    /// The payload is not CBOR of the expected shape.
    #[error("malformed `{schema}` payload: {reason}")]
    Malformed {
        /// The schema this receiver wants.
        schema: &'static str,
        /// The CBOR decoder's reason.
        reason: String,
    },
    /// The payload decoded, but a value is not acceptable (NaN, wrong length, ...).
    #[error("invalid `{schema}` sample: {invalid}")]
    Invalid {
        /// The schema this receiver wants.
        schema: &'static str,
        /// The field and reason.
        invalid: Invalid,
    },
}

/// Why a message could not be encoded (only an I/O failure of the writer; a `Vec` never fails).
#[derive(Debug, thiserror::Error)]
#[error("CBOR encoding of `{schema}` failed: {reason}")]
pub struct EncodeError {
    /// The schema being encoded.
    pub schema: &'static str,
    /// The encoder's reason.
    pub reason: String,
}

/// Encodes a message as one CBOR map.
pub fn encode<M: Message>(message: &M) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::with_capacity(64);
    encode_into(message, &mut out)?;
    Ok(out)
}

/// Encodes a message into `out` (cleared first), reusing its allocation.
pub fn encode_into<M: Message>(message: &M, out: &mut Vec<u8>) -> Result<(), EncodeError> {
    out.clear();
    ciborium::into_writer(message, &mut *out).map_err(|e| EncodeError {
        schema: M::SCHEMA,
        reason: e.to_string(),
    })
}

/// The schema part of a Zenoh encoding string `application/cbor;beamflow/X/v1`, if any.
pub fn schema_of_encoding(encoding: &str) -> Option<&str> {
    let (media, schema) = encoding.split_once(';')?;
    (media == MEDIA_TYPE).then_some(schema)
}

/// Decodes a sample whose Zenoh encoding string is `encoding`: checks the schema, the CBOR and
/// the values.
pub fn decode<M: Message>(encoding: &str, payload: &[u8]) -> Result<M, DecodeError> {
    if schema_of_encoding(encoding) != Some(M::SCHEMA) {
        return Err(DecodeError::WrongSchema {
            expected: M::SCHEMA,
            got: encoding.to_owned(),
        });
    }
    let message: M = ciborium::from_reader(payload).map_err(|e| DecodeError::Malformed {
        schema: M::SCHEMA,
        reason: e.to_string(),
    })?;
    message.check().map_err(|invalid| DecodeError::Invalid {
        schema: M::SCHEMA,
        invalid,
    })?;
    Ok(message)
}

/// Decodes any CBOR payload into a generic value (for tools that log schemas they do not know).
pub fn decode_value(payload: &[u8]) -> Result<ciborium::Value, String> {
    ciborium::from_reader(payload).map_err(|e| e.to_string())
}

/// Checks that every value is finite; names the first that is not as `field[i]`.
pub(crate) fn finite_all(field: &str, values: &[f64]) -> Result<(), Invalid> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(Invalid::new(
            format!("{field}[{i}]"),
            format!("{} is not finite", values[i]),
        )),
        None => Ok(()),
    }
}

/// Checks that one value is finite.
pub(crate) fn finite(field: &str, value: f64) -> Result<(), Invalid> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(Invalid::new(field, format!("{value} is not finite")))
    }
}

/// The `header.stamp_ns` of any beamflow message, read from its CBOR without decoding the rest
/// into a type (recorders and players of streams of any schema).
pub fn header_stamp_ns(payload: &[u8]) -> Option<u64> {
    let value: ciborium::Value = ciborium::from_reader(payload).ok()?;
    let field = |v: &ciborium::Value, name: &str| -> Option<ciborium::Value> {
        v.as_map()?
            .iter()
            .find(|(k, _)| k.as_text() == Some(name))
            .map(|(_, v)| v.clone())
    };
    let header = field(&value, "header")?;
    let stamp = field(&header, "stamp_ns")?;
    stamp.as_integer().and_then(|i| u64::try_from(i).ok())
}
