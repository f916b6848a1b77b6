//! The SLAM's pose graph (issue 15), for viewers and for anyone who checks its loop closures:
//! what slam_toolbox draws as its graph markers and Cartographer as its constraint list
//! (`cartographer_ros`'s `/constraint_list`), as one message.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::Header;
use crate::codec::{Invalid, Message, finite, finite_all};

/// A loop closure of the graph: node `to` matched against an older submap, seen from that
/// submap's node `from` (the one nearest the match).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GraphClosure {
    /// The submap's node nearest the match (an index into the graph's nodes).
    pub from: u32,
    /// The node matched.
    pub to: u32,
    /// The closure search's score: the mean probability of occupancy of the submap under the
    /// scan's points, 0–1.
    pub score: f64,
    /// The optimiser switched it off as an outlier: it does not pull on the graph.
    pub outlier: bool,
    /// The submap's walls fixed the node's heading alone (a corridor, along which the scan
    /// slides): the closure holds no information on the position. Absent: `false`.
    #[serde(default)]
    pub heading_only: bool,
}

/// The mapper's pose graph after an optimisation: every node at its optimised pose, in the
/// order the nodes were made, and every loop closure. Consecutive nodes are joined by a
/// sequential edge (the front end's match), which the message leaves implicit.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PoseGraph {
    /// Header: the stamp of the scan after which the graph was optimised; frame `map`.
    pub header: Header,
    /// The nodes' x, m.
    pub x: Vec<f64>,
    /// The nodes' y, m.
    pub y: Vec<f64>,
    /// The nodes' headings, rad.
    pub theta: Vec<f64>,
    /// The loop closures.
    pub closures: Vec<GraphClosure>,
}
message!(PoseGraph, "beamflow/PoseGraph/v1");

impl PoseGraph {
    fn check_values(&self) -> Result<(), Invalid> {
        let n = self.x.len();
        if self.y.len() != n || self.theta.len() != n {
            return Err(Invalid::new(
                "x, y, theta",
                format!(
                    "{n}, {} and {} nodes: not one of each",
                    self.y.len(),
                    self.theta.len()
                ),
            ));
        }
        finite_all("x", &self.x)?;
        finite_all("y", &self.y)?;
        finite_all("theta", &self.theta)?;
        for (i, c) in self.closures.iter().enumerate() {
            finite(&format!("closures[{i}].score"), c.score)?;
            if c.from as usize >= n || c.to as usize >= n {
                return Err(Invalid::new(
                    format!("closures[{i}]"),
                    format!("joins nodes {} and {} of {n}", c.from, c.to),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    fn graph() -> PoseGraph {
        PoseGraph {
            header: Header::new(5, "map"),
            x: vec![0.0, 1.0, 1.0],
            y: vec![0.0, 0.0, 1.0],
            theta: vec![0.0, 1.5, 3.0],
            closures: vec![GraphClosure {
                from: 0,
                to: 2,
                score: 0.8,
                outlier: false,
                heading_only: false,
            }],
        }
    }

    #[test]
    fn a_graph_goes_through_the_codec_and_a_broken_one_is_refused() {
        let g = graph();
        let bytes = encode(&g).expect("encode");
        let encoding = format!("application/cbor;{}", PoseGraph::SCHEMA);
        assert_eq!(decode::<PoseGraph>(&encoding, &bytes).expect("decode"), g);
        let mut short = graph();
        short.theta.pop();
        assert!(short.check().is_err(), "a node without a heading");
        let mut far = graph();
        far.closures[0].to = 3;
        assert!(
            far.check().is_err(),
            "a closure to a node that is not there"
        );
        let mut nan = graph();
        nan.y[1] = f64::NAN;
        assert!(nan.check().is_err(), "a NaN");
        nan.y[1] = 0.0;
        nan.closures[0].score = f64::INFINITY;
        assert!(nan.check().is_err(), "an infinite score");
    }
}
