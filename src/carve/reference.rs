//! The dense reference carver: every voxel against every camera, one voxel
//! at a time. Too slow for live use (70 M voxels × 16 cameras at 5 mm); it
//! exists so tests can check that the coarse-to-fine carver returns exactly
//! the same voxels. It shares only the geometry with the fast carver (the
//! voxel centres' pixels, `leaf_pixels`, and each top cell's footprint radius,
//! `cell_bounds`) and asks the silhouette itself whether the box around each
//! centre pixel holds foreground, with no dilated masks and no hierarchy.

use super::projection::CamProjector;
use super::{CarveRule, Grid, UNBOUNDED, cell_bounds, leaf_pixels};
use crate::silhouette::Silhouette;

/// Occupied voxels, as a flat `dims[0] × dims[1] × dims[2]` array (x fastest).
/// `top_cell_voxels` must match the carver's (footprints are sized per top cell).
pub fn carve_dense(
    grid: &Grid,
    projectors: &[CamProjector],
    sils: &[Option<&Silhouette>],
    tolerate_misses: u32,
    rule: CarveRule,
    top_cell_voxels: usize,
) -> Vec<bool> {
    let [nx, ny, nz] = grid.dims;
    let t = top_cell_voxels;
    let mut out = vec![false; nx * ny * nz];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let (radius, _) =
                    cell_bounds(grid, projectors, t, rule, [i / t * t, j / t * t, k / t * t]);
                let base = [i & !1, j & !1, k & !1];
                let lane = (i & 1) | ((j & 1) << 1) | ((k & 1) << 2);
                let mut misses = 0;
                for (c, (p, s)) in projectors.iter().zip(sils).enumerate() {
                    let Some(s) = s else { continue };
                    if radius[c] == UNBOUNDED {
                        continue;
                    }
                    let px = leaf_pixels(grid, p, base);
                    if px.ok & (1 << lane) == 0 {
                        continue;
                    }
                    let (u, v, r) = (px.pu[lane] as i64, px.pv[lane] as i64, radius[c] as i64);
                    if !s.any(u - r, u + r, v - r, v + r) {
                        misses += 1;
                    }
                }
                out[(k * ny + j) * nx + i] = misses <= tolerate_misses;
            }
        }
    }
    out
}
