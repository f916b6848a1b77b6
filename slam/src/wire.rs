//! The mapper's grid and scans in wire and file terms: `LaserScan` in, `OccupancyGrid` and
//! map_server maps out.

use beamflow_messages::{Header, LaserScan, OccupancyGrid, Origin2D};
use beamflow_robots::mapfile::MapGrid;

use crate::{LogOddsGrid, Mapper, ScanIn};

/// A LaserScan in the mapper's terms.
pub fn scan_in(s: &LaserScan) -> ScanIn {
    ScanIn {
        angle_min: s.angle_min,
        angle_increment: s.angle_increment,
        range_min: s.range_min,
        range_max: s.range_max,
        ranges: s.ranges.clone(),
    }
}

/// The mapper's grid as a wire message.
pub fn grid_message(mapper: &Mapper, stamp_ns: u64) -> OccupancyGrid {
    grid_message_of(mapper.map(), stamp_ns)
}

/// A grid as a wire message.
pub fn grid_message_of(g: &LogOddsGrid, stamp_ns: u64) -> OccupancyGrid {
    OccupancyGrid {
        next_ns: None,
        header: Header::new(stamp_ns, "map"),
        resolution: g.resolution,
        width: g.width as u32,
        height: g.height as u32,
        origin: Origin2D {
            x: g.origin_x,
            y: g.origin_y,
            theta: 0.0,
        },
        data: g.to_ros(),
    }
}

/// The mapper's grid as a map_server map.
pub fn map_grid(mapper: &Mapper) -> MapGrid {
    map_grid_of(mapper.map())
}

/// A grid as a map_server map.
pub fn map_grid_of(g: &LogOddsGrid) -> MapGrid {
    MapGrid {
        resolution: g.resolution,
        origin: [g.origin_x, g.origin_y, 0.0],
        width: g.width,
        height: g.height,
        data: g.to_ros().into_iter().map(|b| b as i8).collect(),
    }
}
