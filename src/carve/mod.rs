//! Visual-hull carving: silhouettes in, the surface voxels of the person out.
//!
//! A camera keeps a voxel when some foreground pixel lies in the
//! `(2R + 1)²` box around the pixel of the voxel's centre, `R` the voxel's
//! footprint radius in that camera (0 under the centre rule; see
//! `cell_bounds`). A voxel is occupied when every camera that delivered a
//! frame keeps it, except at most `k` (`carve.tolerate_misses`); a camera that
//! cannot see a point (outside its image, behind it) does not carve it.
//!
//! The carver reaches exactly that set coarse to fine. Each camera's
//! silhouette is first dilated by each radius the rig needs
//! ([`tiles::TileMask`]), which turns the rule into "the centre's pixel is
//! set in the dilated mask". Cells of `top_cell_voxels`³ are then tested
//! through a pixel rectangle that provably holds the pixels of all their
//! voxel centres: no set pixel in it, the camera rejects the whole cell;
//! every pixel set, the camera accepts it and its children never test that
//! camera again; otherwise the cell splits in eight, down to single voxels
//! (one bit each). Testing stops at the first camera that rejects.
//! [`reference::carve_dense`] evaluates the rule voxel by voxel on the
//! undilated silhouettes, for tests.
//!
//! Output: a [`Hull`] — an occupancy bitset over the hull's bounding box, the
//! surface voxels (occupied with an empty 6-neighbour, as the paper keeps)
//! in mm, and a block index for fast spatial queries by the tracker.

pub mod ply;
pub mod projection;
pub mod reference;
pub mod tiles;

use crate::silhouette::{Coverage, Silhouette};
use glam::{DVec3, Vec3};
use projection::{CamProjector, F32_SLACK_PX};
use tiles::TileMask;
use voxcap_core::config::Volume;
use voxcap_core::geometry::Camera;

/// The voxel grid of a capture volume.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grid {
    pub min_mm: DVec3,
    pub voxel_mm: f64,
    pub dims: [usize; 3],
}

impl Grid {
    pub fn new(volume: &Volume) -> Self {
        Self {
            min_mm: volume.min_mm,
            voxel_mm: volume.voxel_mm,
            dims: volume.dims(),
        }
    }

    /// Centre of voxel (i, j, k), mm.
    #[inline]
    pub fn centre(&self, i: usize, j: usize, k: usize) -> DVec3 {
        self.min_mm + DVec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * self.voxel_mm
    }

    /// The voxel containing a point, if inside the grid.
    pub fn voxel_of(&self, p: DVec3) -> Option<[usize; 3]> {
        let q = (p - self.min_mm) / self.voxel_mm;
        if q.min_element() < 0.0 {
            return None;
        }
        let v = [q.x as usize, q.y as usize, q.z as usize];
        (v[0] < self.dims[0] && v[1] < self.dims[1] && v[2] < self.dims[2]).then_some(v)
    }

    pub fn voxel_count(&self) -> u64 {
        self.dims.iter().map(|d| *d as u64).product()
    }
}

/// Errors of the carving stage's inputs.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CarveError {
    #[error("{given} silhouettes for a rig of {cameras} cameras")]
    CameraCount { given: usize, cameras: usize },
    #[error("camera {camera} ({id}): silhouette is {got_w}x{got_h}, the camera is {w}x{h}")]
    MaskSize {
        camera: usize,
        id: String,
        got_w: usize,
        got_h: usize,
        w: usize,
        h: usize,
    },
    #[error("no camera delivered a frame")]
    NoCameras,
    #[error("camera {camera} ({id}) does not see any part of the capture volume")]
    BlindCamera { camera: usize, id: String },
    #[error("top cell of {0} voxels: expected a power of two from 2 to 64")]
    TopCell(usize),
    #[error("at most 64 cameras are supported, the rig has {0}")]
    TooManyCameras(usize),
}

/// Counters of one carve (how much work the hierarchy saved).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CarveStats {
    pub cells_tested: u64,
    pub rect_tests: u64,
    pub point_tests: u64,
}

impl std::ops::AddAssign for CarveStats {
    fn add_assign(&mut self, o: Self) {
        self.cells_tested += o.cells_tested;
        self.rect_tests += o.rect_tests;
        self.point_tests += o.point_tests;
    }
}

/// Local occupancy of one top cell: `t × t` rows (`z · t + y`) of `t ≤ 64`
/// bits, and which rows hold any (bit `r` of `written`), so clearing and
/// copying out touch those rows only.
#[derive(Clone, Default)]
struct LocalCube {
    rows: Vec<u64>,
    written: Vec<u64>,
    any: bool,
}

impl LocalCube {
    /// Clears what the last carve wrote, on the cube's first voxel of this one.
    #[inline]
    fn ready(&mut self, t: usize) {
        if !self.any {
            if self.rows.len() != t * t {
                self.rows = vec![0; t * t];
                self.written = vec![0; (t * t).div_ceil(64)];
            } else {
                for (w, word) in self.written.iter_mut().enumerate() {
                    let mut bits = std::mem::take(word);
                    while bits != 0 {
                        self.rows[w * 64 + bits.trailing_zeros() as usize] = 0;
                        bits &= bits - 1;
                    }
                }
            }
            self.any = true;
        }
    }

    /// ORs `bits` into row `r`.
    #[inline]
    fn or(&mut self, r: usize, bits: u64) {
        self.rows[r] |= bits;
        self.written[r / 64] |= 1 << (r % 64);
    }
}

/// The carver for one rig and volume.
pub struct Carver {
    pub grid: Grid,
    projectors: Vec<CamProjector>,
    ids: Vec<String>,
    top: usize,
    tolerate: u32,
    rule: CarveRule,
    top_cells: Vec<[usize; 3]>,
    /// Per top cell and camera: footprint radius and lens deviation bound.
    bounds: CellBounds,
    /// Per camera, the dilated silhouette of each footprint radius it needs.
    masks: Vec<Vec<TileMask>>,
    /// Per camera, the radii (bit `r`) some top cell needs.
    needed: Vec<u64>,
    /// Per camera, the sibling steps of cells of edge `2^l` voxels.
    steps: Vec<[[[f32; 3]; 3]; 7]>,
    cubes: Vec<LocalCube>,
}

/// The result of a carve, reused from frame to frame.
#[derive(Clone, Debug, Default)]
pub struct Hull {
    pub grid: Option<Grid>,
    /// Voxel index of the bitset's first voxel (x a multiple of 64).
    pub origin: [usize; 3],
    /// Voxels covered along y and z; words per row along x.
    pub ny: usize,
    pub nz: usize,
    pub words: usize,
    occ: Vec<u64>,
    surf: Vec<u64>,
    /// Surface voxel centres, mm, sorted by block.
    pub surface_mm: Vec<Vec3>,
    /// Surface voxel grid indices, same order.
    pub surface_idx: Vec<[u16; 3]>,
    pub occupied: u64,
    pub stats: CarveStats,
    /// Block index over the bitset box: `BLOCK`³ voxels per block, CSR offsets.
    block_dims: [usize; 3],
    block_start: Vec<u32>,
    /// Scratch of the surface extraction: rows (`z · ny + y`) holding surface
    /// voxels, and the next free slot of each block.
    surface_rows: Vec<u32>,
    fill: Vec<u32>,
    zero: Vec<u64>,
}

/// Edge of a block of the spatial index, voxels.
pub const BLOCK: usize = 8;

/// When a camera keeps a voxel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CarveRule {
    /// The classic visual hull: the voxel's centre falls in a foreground pixel.
    Centre,
    /// The conservative hull: some foreground pixel lies within the voxel
    /// cube's footprint radius plus `margin_px` of the centre's projection
    /// (rounded to whole pixels, a square box; see `cell_bounds`). The hull
    /// then contains the body: every surface point's voxel is kept (a pixel
    /// is foreground when the body covers its centre, so the rim of a
    /// silhouette needs the margin).
    Footprint { margin_px: f32 },
}

impl CarveRule {
    pub fn from_config(c: &voxcap_core::config::CarveConfig) -> Self {
        match c.rule {
            voxcap_core::config::CarveRuleConfig::Centre => CarveRule::Centre,
            voxcap_core::config::CarveRuleConfig::Footprint => CarveRule::Footprint {
                margin_px: c.margin_px,
            },
        }
    }
}

impl Carver {
    /// The carver a config asks for.
    pub fn from_config(
        cameras: &[Camera],
        volume: &Volume,
        c: &voxcap_core::config::CarveConfig,
    ) -> Result<Self, CarveError> {
        Self::with_rule(
            cameras,
            volume,
            c.top_cell_voxels as usize,
            c.tolerate_misses,
            CarveRule::from_config(c),
        )
    }

    pub fn new(
        cameras: &[Camera],
        volume: &Volume,
        top_cell_voxels: usize,
        tolerate_misses: u32,
    ) -> Result<Self, CarveError> {
        Self::with_rule(
            cameras,
            volume,
            top_cell_voxels,
            tolerate_misses,
            CarveRule::Centre,
        )
    }

    pub fn with_rule(
        cameras: &[Camera],
        volume: &Volume,
        top_cell_voxels: usize,
        tolerate_misses: u32,
        rule: CarveRule,
    ) -> Result<Self, CarveError> {
        if !top_cell_voxels.is_power_of_two() || !(2..=64).contains(&top_cell_voxels) {
            return Err(CarveError::TopCell(top_cell_voxels));
        }
        if cameras.len() > 64 {
            return Err(CarveError::TooManyCameras(cameras.len()));
        }
        let grid = Grid::new(volume);
        let projectors: Vec<CamProjector> = cameras.iter().map(CamProjector::new).collect();
        for (i, p) in projectors.iter().enumerate() {
            if !p.sees_box(volume.min_mm, volume.max_mm) {
                return Err(CarveError::BlindCamera {
                    camera: i,
                    id: cameras[i].id.clone(),
                });
            }
        }
        let t = top_cell_voxels;
        let mut top_cells = Vec::new();
        for k in (0..grid.dims[2]).step_by(t) {
            for j in (0..grid.dims[1]).step_by(t) {
                for i in (0..grid.dims[0]).step_by(t) {
                    top_cells.push([i, j, k]);
                }
            }
        }
        let n = projectors.len();
        let mut bounds = CellBounds {
            radius: Vec::with_capacity(top_cells.len() * n),
            dev: Vec::with_capacity(top_cells.len() * n),
        };
        let mut needed = vec![0u64; n];
        for at in &top_cells {
            let (radius, dev) = cell_bounds(&grid, &projectors, t, rule, *at);
            for (c, r) in radius[..n].iter().enumerate() {
                if *r != UNBOUNDED {
                    needed[c] |= 1 << r;
                }
            }
            bounds.radius.extend_from_slice(&radius[..n]);
            bounds.dev.extend_from_slice(&dev[..n]);
        }
        let masks = projectors
            .iter()
            .zip(&needed)
            .map(|(p, need)| {
                let top = 64 - need.leading_zeros() as usize;
                (0..top)
                    .map(|r| {
                        if need & (1 << r) != 0 {
                            TileMask::new(p.width as usize, p.height as usize, r)
                        } else {
                            TileMask::default()
                        }
                    })
                    .collect()
            })
            .collect();
        let steps = projectors
            .iter()
            .map(|p| std::array::from_fn(|l| p.sibling_steps(1 << l, grid.voxel_mm)))
            .collect();
        Ok(Self {
            grid,
            projectors,
            ids: cameras.iter().map(|c| c.id.clone()).collect(),
            top: t,
            tolerate: tolerate_misses,
            rule,
            top_cells,
            bounds,
            masks,
            needed,
            steps,
            cubes: Vec::new(),
        })
    }

    pub fn camera_count(&self) -> usize {
        self.projectors.len()
    }

    pub fn projector(&self, camera: usize) -> &CamProjector {
        &self.projectors[camera]
    }

    pub fn rule(&self) -> CarveRule {
        self.rule
    }

    fn check(&self, sils: &[Option<&Silhouette>]) -> Result<u64, CarveError> {
        if sils.len() != self.projectors.len() {
            return Err(CarveError::CameraCount {
                given: sils.len(),
                cameras: self.projectors.len(),
            });
        }
        let mut mask = 0u64;
        for (c, s) in sils.iter().enumerate() {
            if let Some(s) = s {
                let p = &self.projectors[c];
                if s.width as i64 != p.width
                    || s.height as i64 != p.height
                    || s.mask.len() != s.width * s.height
                {
                    return Err(CarveError::MaskSize {
                        camera: c,
                        id: self.ids[c].clone(),
                        got_w: s.width,
                        got_h: s.height,
                        w: p.width as usize,
                        h: p.height as usize,
                    });
                }
                mask |= 1 << c;
            }
        }
        if mask == 0 {
            return Err(CarveError::NoCameras);
        }
        Ok(mask)
    }

    /// Carves one frameset; `sils[c]` is `None` for a camera missing from it.
    /// Runs the top cells in parallel on the current rayon pool.
    pub fn carve(
        &mut self,
        sils: &[Option<&Silhouette>],
        out: &mut Hull,
    ) -> Result<(), CarveError> {
        self.carve_impl(sils, out, true)
    }

    /// As [`Self::carve`], on the calling thread only.
    pub fn carve_serial(
        &mut self,
        sils: &[Option<&Silhouette>],
        out: &mut Hull,
    ) -> Result<(), CarveError> {
        self.carve_impl(sils, out, false)
    }

    fn carve_impl(
        &mut self,
        sils: &[Option<&Silhouette>],
        out: &mut Hull,
        parallel: bool,
    ) -> Result<(), CarveError> {
        use rayon::prelude::*;
        let cams = self.check(sils)?;
        let t = self.top;
        if self.cubes.len() < self.top_cells.len() {
            self.cubes
                .resize(self.top_cells.len(), LocalCube::default());
        }
        let needed = &self.needed;
        let dilate = |(c, masks): (usize, &mut Vec<TileMask>)| {
            if let Some(s) = sils[c] {
                for (r, m) in masks.iter_mut().enumerate() {
                    if needed[c] & (1 << r) != 0 {
                        m.build(s);
                    }
                }
            }
        };
        if parallel {
            self.masks.par_iter_mut().enumerate().for_each(dilate);
        } else {
            self.masks.iter_mut().enumerate().for_each(dilate);
        }
        let ctx = Ctx {
            grid: &self.grid,
            proj: &self.projectors,
            sils,
            k: self.tolerate,
            t,
            bounds: &self.bounds,
            masks: &self.masks,
            steps: &self.steps,
        };
        let cells = &self.top_cells;
        let work = |(idx, (cell, cube)): (usize, (&[usize; 3], &mut LocalCube))| -> CarveStats {
            cube.any = false;
            let mut stats = CarveStats::default();
            ctx.top_cell(idx, *cell, cams, cube, &mut stats);
            stats
        };
        let stats: CarveStats = if parallel {
            cells
                .par_iter()
                .zip(self.cubes.par_iter_mut())
                .enumerate()
                .map(work)
                .reduce(CarveStats::default, |mut a, b| {
                    a += b;
                    a
                })
        } else {
            let mut s = CarveStats::default();
            for pair in cells.iter().zip(self.cubes.iter_mut()).enumerate() {
                s += work(pair);
            }
            s
        };
        out.assemble(&self.grid, t, cells, &self.cubes);
        out.stats = stats;
        Ok(())
    }
}

/// A radius entry for a camera that cannot bound the voxels of a top cell
/// (too close, or beyond its lens model): it does not carve there.
pub(crate) const UNBOUNDED: u8 = u8::MAX;

/// The largest footprint radius the carver dilates by, pixels. A camera whose
/// voxel footprints are wider in some top cell (one within a few hundred mm
/// of the volume) does not carve that cell.
pub const MAX_RADIUS_PX: f32 = 31.0;

/// Per top cell and camera (cells in the carver's order, `cameras` entries
/// each): the footprint radius in whole pixels and the bound on the lens
/// distortion's Jacobian minus the identity (the children's rectangles use it).
struct CellBounds {
    radius: Vec<u8>,
    dev: Vec<f32>,
}

/// The footprint radius `R` of a top cell in each camera and its lens
/// deviation bound (see [`CellBounds`]). A camera keeps a voxel of the cell
/// when some foreground pixel lies in the `(2R + 1)²` box around the pixel
/// of its centre: `R` is the cube's footprint radius plus the rule's margin,
/// in pixels, rounded to the nearest whole pixel (a pixel whose centre lies
/// within the radius of the projected centre is in the box). The centre
/// rule has `R = 0`.
pub(crate) fn cell_bounds(
    grid: &Grid,
    proj: &[CamProjector],
    t: usize,
    rule: CarveRule,
    at: [usize; 3],
) -> ([u8; 64], [f32; 64]) {
    let (cube_half, margin) = match rule {
        CarveRule::Centre => (0.0, 0.0),
        CarveRule::Footprint { margin_px } => {
            (grid.voxel_mm * 3f64.sqrt() * 0.5, margin_px.max(0.0))
        }
    };
    let (c, h) = top_cell_box(grid, t, at);
    let mut radius = [UNBOUNDED; 64];
    let mut dev = [0.0f32; 64];
    for (cam, p) in proj.iter().enumerate() {
        let (kpx, l) = p.top_bounds(c, h, cube_half);
        let r = (kpx + margin + 0.5 + F32_SLACK_PX).floor();
        if r.is_finite() && l.is_finite() && r <= MAX_RADIUS_PX {
            radius[cam] = r as u8;
            dev[cam] = l;
        }
    }
    (radius, dev)
}

struct Ctx<'a> {
    grid: &'a Grid,
    proj: &'a [CamProjector],
    sils: &'a [Option<&'a Silhouette>],
    k: u32,
    t: usize,
    bounds: &'a CellBounds,
    masks: &'a [Vec<TileMask>],
    steps: &'a [[[[f32; 3]; 3]; 7]],
}

/// The voxel-centre box of the top cell at `at`, clipped to the grid: its centre and half-diagonal.
pub(crate) fn top_cell_box(grid: &Grid, t: usize, at: [usize; 3]) -> (DVec3, f64) {
    let d = grid.dims;
    let end = [
        (at[0] + t).min(d[0]),
        (at[1] + t).min(d[1]),
        (at[2] + t).min(d[2]),
    ];
    let lo = grid.centre(at[0], at[1], at[2]);
    let hi = grid.centre(end[0] - 1, end[1] - 1, end[2] - 1);
    ((lo + hi) * 0.5, (hi - lo).length() * 0.5)
}

/// The centre pixels of camera `proj` for the eight voxels of the 2-aligned
/// block at `base` (`pu`, `pv`, and `ok` for the lanes it can project); the
/// shared leaf computation of both carvers.
#[inline]
pub(crate) fn leaf_pixels(
    grid: &Grid,
    proj: &CamProjector,
    base: [usize; 3],
) -> projection::Centres8 {
    let sib = proj.siblings(grid.centre(base[0], base[1], base[2]), 1, grid.voxel_mm);
    proj.centres8(&sib)
}

/// Which of eight sibling voxels a camera keeps (bit i for lane i): those
/// whose centre pixel is set in the dilated mask, lies outside the image, or
/// cannot be projected.
#[inline]
fn leaf_batch(mask: &TileMask, r: &projection::Centres8) -> u8 {
    let (w, h) = (mask.width() as i32, mask.height() as i32);
    let mut keep = !r.ok;
    for i in 0..8 {
        let (u, v) = (r.pu[i], r.pv[i]);
        let inside = u >= 0 && v >= 0 && u < w && v < h;
        let (u, v) = if inside {
            (u as usize, v as usize)
        } else {
            (0, 0)
        };
        keep |= ((!inside | mask.pixel(u, v)) as u8) << i;
    }
    keep
}

impl<'a> Ctx<'a> {
    fn top_cell(
        &self,
        idx: usize,
        at: [usize; 3],
        cams: u64,
        cube: &mut LocalCube,
        stats: &mut CarveStats,
    ) {
        let t = self.t;
        let n = self.proj.len();
        let radius = &self.bounds.radius[idx * n..(idx + 1) * n];
        let dev = &self.bounds.dev[idx * n..(idx + 1) * n];
        let (centre, half) = top_cell_box(self.grid, t, at);
        // A camera that cannot bound this cell's voxels does not carve them.
        let mut cams = cams;
        for (c, r) in radius.iter().enumerate() {
            if *r == UNBOUNDED {
                cams &= !(1 << c);
            }
        }
        let mut unresolved = cams;
        let mut misses = 0;
        let mut order = cams;
        stats.cells_tested += 1;
        let slack = F32_SLACK_PX as f64;
        while order != 0 {
            let cam = order.trailing_zeros() as usize;
            order &= order - 1;
            // Inner: the voxel centres' pixels; outer: that grown by the
            // footprint radius, which holds every pixel that could keep one.
            let Some(([u0, u1, v0, v1], [a0, a1, b0, b1])) = self.proj[cam].rect_pair(
                centre,
                half,
                radius[cam] as f64 + 2.0 * slack,
                2.0 * slack,
            ) else {
                continue;
            };
            stats.rect_tests += 1;
            let sil = self.sils[cam].expect("present");
            if sil.count(u0, u1, v0, v1) == 0 {
                misses += 1;
                unresolved &= !(1 << cam);
                if misses > self.k {
                    return;
                }
            } else if sil.coverage(a0, a1, b0, b1) == Coverage::Full {
                unresolved &= !(1 << cam);
            }
        }
        let d = self.grid.dims;
        let end = [
            (at[0] + t).min(d[0]),
            (at[1] + t).min(d[1]),
            (at[2] + t).min(d[2]),
        ];
        if unresolved == 0 {
            self.set(at, at, end, cube);
            return;
        }
        let mut hint = unresolved.trailing_zeros() as usize;
        let cell = TopCell { radius, dev };
        self.descend(at, at, t, unresolved, misses, &cell, cube, &mut hint, stats);
    }

    /// Recurses into a partial cell of edge `s` at `at`: [`Self::leaves`]
    /// for the last level, [`Self::children`] above it.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn descend(
        &self,
        top: [usize; 3],
        at: [usize; 3],
        s: usize,
        unresolved: u64,
        misses: u32,
        cell: &TopCell,
        cube: &mut LocalCube,
        hint: &mut usize,
        stats: &mut CarveStats,
    ) {
        if s == 2 {
            self.leaves(top, at, unresolved, misses, cell, cube, hint, stats);
        } else {
            self.children(top, at, s, unresolved, misses, cell, cube, hint, stats);
        }
    }

    /// The eight voxels of the partial 2 × 2 × 2 cell at `at`: each
    /// unresolved camera tests their centre pixels in its dilated mask,
    /// and the survivors are set.
    #[allow(clippy::too_many_arguments)]
    fn leaves(
        &self,
        top: [usize; 3],
        at: [usize; 3],
        unresolved: u64,
        misses: u32,
        cell: &TopCell,
        cube: &mut LocalCube,
        hint: &mut usize,
        stats: &mut CarveStats,
    ) {
        // Lanes are x | y << 1 | z << 2; clip the ones beyond the grid.
        let d = self.grid.dims;
        let mut alive = 0xFFu8;
        if at[0] + 1 >= d[0] {
            alive &= 0x55;
        }
        if at[1] + 1 >= d[1] {
            alive &= 0x33;
        }
        if at[2] + 1 >= d[2] {
            alive &= 0x0F;
        }
        let mut miss = [misses; 8];
        let mut order = unresolved;
        let mut next = (order & (1 << *hint) != 0).then_some(*hint);
        let first = self.grid.centre(at[0], at[1], at[2]);
        while order != 0 && alive != 0 {
            let cam = next
                .take()
                .unwrap_or_else(|| order.trailing_zeros() as usize);
            order &= !(1 << cam);
            let mask = &self.masks[cam][cell.radius[cam] as usize];
            stats.point_tests += POP8[alive as usize] as u64;
            // What `leaf_pixels` computes, with the steps looked up.
            let sib = self.proj[cam].siblings_at(first, &self.steps[cam][0]);
            let px = self.proj[cam].centres8(&sib);
            let killed = alive & !leaf_batch(mask, &px);
            if killed != 0 {
                *hint = cam;
                alive &= !self.count_misses(killed, &mut miss);
            }
        }
        stats.cells_tested += POP8[alive as usize] as u64;
        if alive == 0 {
            return;
        }
        let t = self.t;
        cube.ready(t);
        let x0 = at[0] - top[0];
        for (yz, row) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let pair = (alive >> (2 * yz + 4 * row)) & 3;
            if pair != 0 {
                let r = (at[2] + row - top[2]) * t + (at[1] + yz - top[1]);
                cube.or(r, (pair as u64) << x0);
            }
        }
    }

    /// Counts a camera's misses on the lanes it `rejected`; the lanes that
    /// now miss more than `k` cameras are returned (dead).
    #[inline]
    fn count_misses(&self, rejected: u8, miss: &mut [u32; 8]) -> u8 {
        if self.k == 0 {
            return rejected;
        }
        let mut dead = 0u8;
        let mut lanes = rejected;
        while lanes != 0 {
            let i = lanes.trailing_zeros() as usize;
            lanes &= lanes - 1;
            miss[i] += 1;
            if miss[i] > self.k {
                dead |= 1 << i;
            }
        }
        dead
    }

    /// Classifies the eight children of the partial cell at `at` (edge
    /// `s ≥ 4`) in every camera still unresolved, eight at a time, and
    /// recurses.
    #[allow(clippy::too_many_arguments)]
    fn children(
        &self,
        top: [usize; 3],
        at: [usize; 3],
        s: usize,
        unresolved: u64,
        misses: u32,
        cell: &TopCell,
        cube: &mut LocalCube,
        hint: &mut usize,
        stats: &mut CarveStats,
    ) {
        let h = s / 2;
        let d = self.grid.dims;
        let mut alive = 0u8;
        for (i, b) in projection::CHILD_OFFSETS.iter().enumerate() {
            let c = [at[0] + b[0] * h, at[1] + b[1] * h, at[2] + b[2] * h];
            if c[0] < d[0] && c[1] < d[1] && c[2] < d[2] {
                alive |= 1 << i;
            }
        }
        let mut unres = [unresolved; 8];
        let mut miss = [misses; 8];
        let v = self.grid.voxel_mm;
        let off = (h as f64 - 1.0) * 0.5 * v;
        let first = self.grid.centre(at[0], at[1], at[2]) + DVec3::splat(off);
        let half_edge = ((h as f64 - 1.0) * v * 0.5) as f32;
        let level = h.trailing_zeros() as usize;
        let mut order = unresolved;
        let mut next = (order & (1 << *hint) != 0).then_some(*hint);
        while order != 0 && alive != 0 {
            let cam = next
                .take()
                .unwrap_or_else(|| order.trailing_zeros() as usize);
            order &= !(1 << cam);
            let r = cell.radius[cam] as i32;
            let mask = &self.masks[cam][r as usize];
            let bit = 1u64 << cam;
            stats.rect_tests += POP8[alive as usize] as u64;
            let sib = self.proj[cam].siblings_at(first, &self.steps[cam][level]);
            // Each child's rectangle holds its voxel centres' pixels (a
            // second slack covers the leaves' own f32 rounding). The camera
            // rejects a child when no pixel of it is set in the dilated
            // mask, and accepts it when every one is.
            let rects = self.proj[cam].rects8(&sib, half_edge, 2.0 * F32_SLACK_PX, cell.dev[cam]);
            let (mut rejected, mut accepted) = (0u8, 0u8);
            let mut lanes = alive & rects.ok;
            while lanes != 0 {
                let i = lanes.trailing_zeros() as usize;
                lanes &= lanes - 1;
                let [a0, a1, b0, b1] = rects.get(i);
                let (any, all) = mask.query(a0, a1, b0, b1).unwrap_or_else(|| {
                    let sil = self.sils[cam].expect("present");
                    let (a0, a1, b0, b1) = (a0 as i64, a1 as i64, b0 as i64, b1 as i64);
                    let r = r as i64;
                    (
                        sil.any(a0 - r, a1 + r, b0 - r, b1 + r),
                        sil.coverage(a0, a1, b0, b1) == Coverage::Full,
                    )
                });
                rejected |= (!any as u8) << i;
                accepted |= ((any & all) as u8) << i;
            }
            // Without branches: which lanes are done is unpredictable.
            let done = rejected | accepted;
            for (i, u) in unres.iter_mut().enumerate() {
                *u &= !(bit * ((done >> i) & 1) as u64);
            }
            if rejected != 0 {
                *hint = cam;
                alive &= !self.count_misses(rejected, &mut miss);
            }
        }
        stats.cells_tested += POP8[alive as usize] as u64;
        while alive != 0 {
            let i = alive.trailing_zeros() as usize;
            alive &= alive - 1;
            let b = projection::CHILD_OFFSETS[i];
            let c = [at[0] + b[0] * h, at[1] + b[1] * h, at[2] + b[2] * h];
            if unres[i] == 0 {
                let end = [
                    (c[0] + h).min(d[0]),
                    (c[1] + h).min(d[1]),
                    (c[2] + h).min(d[2]),
                ];
                self.set(top, c, end, cube);
            } else {
                self.descend(top, c, h, unres[i], miss[i], cell, cube, hint, stats);
            }
        }
    }

    fn set(&self, top: [usize; 3], at: [usize; 3], end: [usize; 3], cube: &mut LocalCube) {
        let t = self.t;
        cube.ready(t);
        let x0 = at[0] - top[0];
        let x1 = end[0] - top[0];
        let bits = if x1 - x0 == 64 {
            u64::MAX
        } else {
            ((1u64 << (x1 - x0)) - 1) << x0
        };
        for z in at[2]..end[2] {
            for y in at[1]..end[1] {
                cube.or((z - top[2]) * t + (y - top[1]), bits);
            }
        }
    }
}

/// Set bits of each byte (the baseline x86-64 target has no popcount).
const POP8: [u8; 256] = {
    let mut t = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        t[i] = (i as u32).count_ones() as u8;
        i += 1;
    }
    t
};

/// The per-camera bounds of the top cell being carved.
struct TopCell<'a> {
    radius: &'a [u8],
    dev: &'a [f32],
}

impl Hull {
    fn assemble(&mut self, grid: &Grid, t: usize, cells: &[[usize; 3]], cubes: &[LocalCube]) {
        self.grid = Some(*grid);
        self.occupied = 0;
        // Bounding box of the non-empty top cells.
        let mut lo = [usize::MAX; 3];
        let mut hi = [0usize; 3];
        for (c, cube) in cells.iter().zip(cubes) {
            if cube.any {
                for a in 0..3 {
                    lo[a] = lo[a].min(c[a]);
                    hi[a] = hi[a].max((c[a] + t).min(grid.dims[a]));
                }
            }
        }
        if lo[0] == usize::MAX {
            self.surface_mm.clear();
            self.surface_idx.clear();
            self.origin = [0; 3];
            self.ny = 0;
            self.nz = 0;
            self.words = 0;
            self.occ.clear();
            self.surf.clear();
            self.block_dims = [0; 3];
            self.block_start.clear();
            return;
        }
        let ox = lo[0] / 64 * 64;
        self.origin = [ox, lo[1], lo[2]];
        self.words = (hi[0] - ox).div_ceil(64);
        self.ny = hi[1] - lo[1];
        self.nz = hi[2] - lo[2];
        let n = self.words * self.ny * self.nz;
        self.occ.clear();
        self.occ.resize(n, 0);
        for (c, cube) in cells.iter().zip(cubes) {
            if !cube.any {
                continue;
            }
            let word = (c[0] - ox) / 64;
            let shift = (c[0] - ox) % 64;
            // Rows beyond the grid are never written.
            for (w, bits) in cube.written.iter().enumerate() {
                let mut bits = *bits;
                while bits != 0 {
                    let r = w * 64 + bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    let (z, y) = (r / t, r % t);
                    let row = (c[2] + z - lo[2]) * self.ny + (c[1] + y - lo[1]);
                    self.occ[row * self.words + word] |= cube.rows[r] << shift;
                }
            }
        }
        self.extract_surface(grid);
    }

    /// Marks the surface (occupied with an empty 6-neighbour), counts the
    /// occupied voxels and sorts the surface voxels into the block index.
    /// Rows without occupied voxels (most of the box) are skipped; the
    /// blocks are counted in the same pass.
    fn extract_surface(&mut self, grid: &Grid) {
        let w = self.words;
        let (ny, nz) = (self.ny, self.nz);
        self.surf.clear();
        self.surf.resize(self.occ.len(), 0);
        self.surface_rows.clear();
        // Block index: `BLOCK`³ voxels per block; a block is 8 voxels along
        // x, one byte of a row's word.
        const _: () = assert!(BLOCK == 8);
        let bd = [
            (w * 64).div_ceil(BLOCK),
            ny.div_ceil(BLOCK),
            nz.div_ceil(BLOCK),
        ];
        self.block_dims = bd;
        let nb = bd[0] * bd[1] * bd[2];
        self.block_start.clear();
        self.block_start.resize(nb + 1, 0);
        // The first block of row (y, z), plus one (counts go one ahead for the prefix sum).
        let row_block = |y: usize, z: usize| ((z / BLOCK) * bd[1] + y / BLOCK) * bd[0];
        let occ = &self.occ;
        let mut occupied = 0u64;
        self.zero.clear();
        self.zero.resize(w, 0);
        let zero = &self.zero[..];
        let row = |y: usize, z: usize, dy: isize, dz: isize| -> &[u64] {
            let (yy, zz) = (y as isize + dy, z as isize + dz);
            if yy < 0 || zz < 0 || yy as usize >= ny || zz as usize >= nz {
                return zero;
            }
            let r = (zz as usize * ny + yy as usize) * w;
            &occ[r..r + w]
        };
        for z in 0..nz {
            for y in 0..ny {
                let r = z * ny + y;
                let me = &occ[r * w..(r + 1) * w];
                if me.iter().all(|m| *m == 0) {
                    continue;
                }
                let (ym, yp, zm, zp) = (
                    row(y, z, -1, 0),
                    row(y, z, 1, 0),
                    row(y, z, 0, -1),
                    row(y, z, 0, 1),
                );
                let surf = &mut self.surf[r * w..(r + 1) * w];
                let counts = &mut self.block_start[row_block(y, z) + 1..];
                let mut any = 0u64;
                for x in 0..w {
                    let m = me[x];
                    if m == 0 {
                        continue;
                    }
                    occupied += m.count_ones() as u64;
                    let prev = if x > 0 { me[x - 1] } else { 0 };
                    let next = if x + 1 < w { me[x + 1] } else { 0 };
                    let left = (m << 1) | (prev >> 63);
                    let right = (m >> 1) | (next << 63);
                    let interior = left & right & ym[x] & yp[x] & zm[x] & zp[x];
                    let s = m & !interior;
                    surf[x] = s;
                    any |= s;
                    if s != 0 {
                        for (k, byte) in s.to_le_bytes().into_iter().enumerate() {
                            counts[x * 8 + k] += POP8[byte as usize] as u32;
                        }
                    }
                }
                if any != 0 {
                    self.surface_rows.push(r as u32);
                }
            }
        }
        self.occupied = occupied;
        for i in 0..nb {
            self.block_start[i + 1] += self.block_start[i];
        }
        // Every slot below `total` is written below: resizing (not clearing
        // first) fills only what the last frame's surface did not reach.
        let total = self.block_start[nb] as usize;
        self.surface_mm.resize(total, Vec3::ZERO);
        self.surface_idx.resize(total, [0; 3]);
        self.fill.clear();
        self.fill.extend_from_slice(&self.block_start);
        let o = self.origin;
        for &r in &self.surface_rows {
            let r = r as usize;
            let (y, z) = (r % ny, r / ny);
            let (gj, gk) = (o[1] + y, o[2] + z);
            // The y and z of `grid.centre`, computed once per row.
            let yz = grid.centre(0, gj, gk).as_vec3();
            let fill = &mut self.fill[row_block(y, z)..];
            for xw in 0..w {
                let mut bits = self.surf[r * w + xw];
                while bits != 0 {
                    let b = bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    let x = xw * 64 + b;
                    let slot = &mut fill[x / BLOCK];
                    let gi = o[0] + x;
                    let px = (grid.min_mm.x + (gi as f64 + 0.5) * grid.voxel_mm) as f32;
                    self.surface_idx[*slot as usize] = [gi as u16, gj as u16, gk as u16];
                    self.surface_mm[*slot as usize] = Vec3::new(px, yz.y, yz.z);
                    *slot += 1;
                }
            }
        }
    }

    pub fn surface_count(&self) -> usize {
        self.surface_mm.len()
    }

    /// Whether voxel (i, j, k) of the grid is occupied.
    pub fn is_occupied(&self, v: [usize; 3]) -> bool {
        let o = self.origin;
        if v[0] < o[0] || v[1] < o[1] || v[2] < o[2] {
            return false;
        }
        let (x, y, z) = (v[0] - o[0], v[1] - o[1], v[2] - o[2]);
        if x >= self.words * 64 || y >= self.ny || z >= self.nz {
            return false;
        }
        let w = self.occ[(z * self.ny + y) * self.words + x / 64];
        (w >> (x % 64)) & 1 == 1
    }

    /// Whether the point `p` (mm, world) lies in one of the hull's occupied
    /// voxels (false for a hull without a grid or a point outside it).
    pub fn occupied_at(&self, p: glam::DVec3) -> bool {
        self.grid
            .as_ref()
            .and_then(|g| g.voxel_of(p))
            .is_some_and(|v| self.is_occupied(v))
    }

    /// Whether voxel (i, j, k) is a surface voxel.
    pub fn is_surface(&self, v: [usize; 3]) -> bool {
        let o = self.origin;
        if v[0] < o[0] || v[1] < o[1] || v[2] < o[2] {
            return false;
        }
        let (x, y, z) = (v[0] - o[0], v[1] - o[1], v[2] - o[2]);
        if x >= self.words * 64 || y >= self.ny || z >= self.nz {
            return false;
        }
        let w = self.surf[(z * self.ny + y) * self.words + x / 64];
        (w >> (x % 64)) & 1 == 1
    }

    /// All occupied voxels' grid indices (for tests and exports; allocates).
    pub fn occupied_voxels(&self) -> Vec<[usize; 3]> {
        let mut out = Vec::with_capacity(self.occupied as usize);
        for z in 0..self.nz {
            for y in 0..self.ny {
                for xw in 0..self.words {
                    let mut bits = self.occ[(z * self.ny + y) * self.words + xw];
                    while bits != 0 {
                        let b = bits.trailing_zeros() as usize;
                        bits &= bits - 1;
                        out.push([
                            self.origin[0] + xw * 64 + b,
                            self.origin[1] + y,
                            self.origin[2] + z,
                        ]);
                    }
                }
            }
        }
        out
    }

    /// Calls `f` with every slice of surface points whose block meets the
    /// box `[lo, hi]` (mm), and the index of the slice's first point in
    /// [`Self::surface_mm`]. Points in those blocks may lie slightly outside the box.
    pub fn for_blocks_in(&self, lo: Vec3, hi: Vec3, f: impl FnMut(usize, &[Vec3])) {
        self.for_blocks_near(lo, hi, None, f)
    }

    /// As [`Self::for_blocks_in`], over the blocks that may hold a point
    /// within `lim` of the segment from `a` to `b` only (a block whose
    /// centre is farther than `lim` plus its half-diagonal holds none).
    pub fn for_blocks_near_segment(
        &self,
        a: Vec3,
        b: Vec3,
        lim: f32,
        f: impl FnMut(usize, &[Vec3]),
    ) {
        let l = Vec3::splat(lim);
        self.for_blocks_near(a.min(b) - l, a.max(b) + l, Some((a, b, lim)), f)
    }

    fn for_blocks_near(
        &self,
        lo: Vec3,
        hi: Vec3,
        near: Option<(Vec3, Vec3, f32)>,
        mut f: impl FnMut(usize, &[Vec3]),
    ) {
        let Some(g) = self.grid else { return };
        if self.block_start.is_empty() {
            return;
        }
        let v = g.voxel_mm as f32;
        let gmin = g.min_mm.as_vec3();
        let to_block = |p: Vec3, a: usize| -> isize {
            let q = ((p[a] - gmin[a]) / v).floor() as isize - self.origin[a] as isize;
            q.div_euclid(BLOCK as isize)
        };
        let bd = self.block_dims;
        let range = |a: usize| -> Option<(usize, usize)> {
            let b0 = to_block(lo, a).max(0);
            let b1 = to_block(hi, a).min(bd[a] as isize - 1);
            (b0 <= b1).then_some((b0 as usize, b1 as usize))
        };
        let (Some((x0, x1)), Some((y0, y1)), Some((z0, z1))) = (range(0), range(1), range(2))
        else {
            return;
        };
        let block_mm = BLOCK as f32 * v;
        let centre_of = |b: usize, a: usize| -> f32 {
            gmin[a] + ((self.origin[a] + b * BLOCK) as f32 + BLOCK as f32 * 0.5) * v
        };
        // Capsule culling per block: the segment, 1/|seg|², and the reach
        // squared (the limit plus a block's half-diagonal).
        let cull = near.map(|(a, b, lim)| {
            let seg = b - a;
            let reach = lim + block_mm * 0.5 * 3f32.sqrt();
            (a, seg, 1.0 / seg.length_squared().max(1e-9), reach * reach)
        });
        for bz in z0..=z1 {
            for by in y0..=y1 {
                let row = (bz * bd[1] + by) * bd[0];
                let Some((a, seg, inv_len2, reach2)) = cull else {
                    let s = self.block_start[row + x0] as usize;
                    let e = self.block_start[row + x1 + 1] as usize;
                    if e > s {
                        f(s, &self.surface_mm[s..e]);
                    }
                    continue;
                };
                if self.block_start[row + x0] == self.block_start[row + x1 + 1] {
                    continue; // no point in the row's blocks
                }
                let (cy, cz) = (centre_of(by, 1), centre_of(bz, 2));
                // Runs of consecutive kept blocks go to `f` as one slice. An
                // empty block needs no test: it joins a run (adding no point).
                let mut run: Option<usize> = None;
                for bx in x0..=x1 + 1 {
                    let keep = bx <= x1 && {
                        let empty = self.block_start[row + bx] == self.block_start[row + bx + 1];
                        empty || {
                            let q = Vec3::new(centre_of(bx, 0), cy, cz) - a;
                            let t = (q.dot(seg) * inv_len2).clamp(0.0, 1.0);
                            (q - seg * t).length_squared() <= reach2
                        }
                    };
                    match (keep, run) {
                        (true, None) => run = Some(bx),
                        (false, Some(start)) => {
                            let s = self.block_start[row + start] as usize;
                            let e = self.block_start[row + bx] as usize;
                            if e > s {
                                f(s, &self.surface_mm[s..e]);
                            }
                            run = None;
                        }
                        _ => {}
                    }
                }
            }
        }
    }
}
