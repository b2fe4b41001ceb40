//! The runtime's own payload headers on iceoryx2 blob channels (`repr(C)`, `ZeroCopySend`),
//! beside the transport's generic ones: the occupancy grid as the frontier actor needs it.

use crate::transport::BlobHeader;
use iceoryx2::prelude::ZeroCopySend;

/// Cell flag: navigable (occupancy slice free, floor slice not).
pub const GRID_NAVIGABLE: u8 = 1;
/// Cell flag: on the agent's 4-connected island.
pub const GRID_ISLAND: u8 = 2;
/// Cell flag: explored.
pub const GRID_EXPLORED: u8 = 4;

/// Header of an occupancy grid sample: one byte of flags ([`GRID_NAVIGABLE`], [`GRID_ISLAND`],
/// [`GRID_EXPLORED`]) per cell, row-major, `depth` rows of `width` cells; row `r`, column `c`
/// is map cell `(min_x + c, min_z + r)` of side `cell_m` (metres, habitat frame).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct OccupancyHeader {
    /// Episode index in the run.
    pub episode: u32,
    /// Step the grid was made at.
    pub step: u32,
    /// Columns (along x).
    pub width: u32,
    /// Rows (along z).
    pub depth: u32,
    /// Smallest cell, x.
    pub min_x: i32,
    /// Smallest cell, z.
    pub min_z: i32,
    /// Cell side (metres).
    pub cell_m: f32,
    /// Floor height (metres, habitat y).
    pub floor_y: f32,
    /// Agent floor position x (metres).
    pub agent_x: f32,
    /// Agent floor position z (metres).
    pub agent_z: f32,
    /// The cell the island was grown from, x.
    pub agent_cell_x: i32,
    /// The cell the island was grown from, z.
    pub agent_cell_z: i32,
}

impl BlobHeader for OccupancyHeader {}
