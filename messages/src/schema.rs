//! The messages' JSON Schemas, for tools that describe streams: the MCAP recorder's schema
//! records (`nodes/mcap-recorder`). Derived from the types (`schemars`), so they follow the
//! wire: field names, the serde defaults (an optional field is not `required`), the doc
//! comments as descriptions.

use crate::codec::Message;
use crate::types::*;

/// The JSON Schema (draft 2020-12, with the fields' documentation) of the message whose
/// schema name is `schema` (`beamflow/JointState/v1`), for tools that describe streams (the
/// MCAP recorder's schema records); `None` for a name this crate does not define.
pub fn json_schema(schema: &str) -> Option<String> {
    macro_rules! each {
        ($($t:ty),* $(,)?) => {
            $(
                if schema == <$t as Message>::SCHEMA {
                    return Some(schemars::schema_for!($t).as_value().to_string());
                }
            )*
        };
    }
    each!(
        JointState,
        JointSetpoint,
        JointEffort,
        Target,
        TrackingStatus,
        Twist,
        Odometry,
        Pose2D,
        LaserScan,
        OccupancyGrid,
        NodeStats,
        Aim,
        BeamState,
        Imaging,
        Proximity,
        DoseGrid,
        SafetyState,
        PoseGraph,
    );
    None
}
