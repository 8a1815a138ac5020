//! Skeleton tracking (section III): the hierarchical estimation of the
//! paper. For every frameset, root first, then its children and their
//! descendants, each joint
//! 1. predicts its parameters with GM(1,1) (or constant velocity),
//! 2. searches around the prediction for the cylinder rotation (α, β) that
//!    maximises eq 8 — the surface voxels inside its cylinder,
//! 3. converts α, β to θ, ψ by eqs 6–7,
//! 4. places itself and its descendants by eqs 1–3,
//! 5. appends the result to its grey series.
//!
//! Beyond the paper: the root's position is searched with the torso and both
//! thighs (the hips anchor it vertically); the girdles (hips, shoulders), which
//! carry no cylinder, turn as rigid pairs about the spine to fit the limbs
//! below them (left/right consistency); knees cannot bend forward; the arm
//! and leg searches ignore voxels the torso cylinder already explains; and a
//! collapse of the total fitness (tracking loss) widens every search until
//! the fit recovers.

pub mod fitness;
pub mod init;
pub mod predict;

use crate::body::{
    BodyProfile, Cylinder, State, cylinder_from_skeleton, direction, skeleton_from_cylinder,
};
use crate::carve::Hull;
use fitness::{ChunkBounds, LocalPoints, Section};
use glam::{DQuat, DVec3};
use predict::{PredictorKind, Series, SeriesKind};
use rayon::prelude::*;
use std::cell::RefCell;
use std::collections::VecDeque;
use std::f64::consts::PI;
use voxcap_core::skeleton::{JOINT_COUNT, Joint, JointPositions};

/// What a candidate direction costs beyond its fit (joint limits), relative
/// to the fit; `Sync`, as a chain's starts are searched in parallel. Never
/// negative: searches skip it for candidates whose fit alone already loses.
type Penalty<'a> = &'a (dyn Fn(DVec3) -> f64 + Sync);
/// The same for a two-bone chain (upper, lower).
type PairPenalty<'a> = &'a (dyn Fn(DVec3, DVec3) -> f64 + Sync);

/// The six unit steps of a hill climb in space (root search, head search).
const AXES: [DVec3; 6] = [
    DVec3::X,
    DVec3::NEG_X,
    DVec3::Y,
    DVec3::NEG_Y,
    DVec3::Z,
    DVec3::NEG_Z,
];

/// The legs, left first (the order they are fitted in): hip, knee, ankle
/// and foot joints; thigh, shank and foot cylinders.
pub const LEGS: [(Joint, Joint, Joint, Joint, Cylinder, Cylinder, Cylinder); 2] = [
    (
        Joint::LHip,
        Joint::LKnee,
        Joint::LAnkle,
        Joint::LFoot,
        Cylinder::LThigh,
        Cylinder::LShank,
        Cylinder::LFoot,
    ),
    (
        Joint::RHip,
        Joint::RKnee,
        Joint::RAnkle,
        Joint::RFoot,
        Cylinder::RThigh,
        Cylinder::RShank,
        Cylinder::RFoot,
    ),
];

/// The arms, left then right: shoulder, elbow and hand joints, upper-arm and
/// forearm cylinders.
pub const ARMS: [(Joint, Joint, Joint, Cylinder, Cylinder); 2] = [
    (
        Joint::LShoulder,
        Joint::LElbow,
        Joint::LHand,
        Cylinder::LUpperArm,
        Cylinder::LForearm,
    ),
    (
        Joint::RShoulder,
        Joint::RElbow,
        Joint::RHand,
        Cylinder::RUpperArm,
        Cylinder::RForearm,
    ),
];

/// Tracker settings.
#[derive(Clone, Debug)]
pub struct TrackParams {
    pub predictor: PredictorKind,
    /// Samples in each grey series.
    pub window: usize,
    /// Shell tolerance added to every radius (about one voxel), mm.
    pub tolerance_mm: f64,
    /// First step of a direction search, degrees (the coarse grid spans ±2 steps).
    pub step_deg: f64,
    /// Smallest step, degrees.
    pub min_step_deg: f64,
    /// First step of the root search, mm.
    pub root_step_mm: f64,
    /// Arm and leg searches ignore voxels inside the torso's section: an
    /// ellipse `torso_width` × the torso radius across (along the girdle)
    /// and `torso_depth` × it front to back.
    pub exclude_torso: bool,
    pub torso_width: f64,
    pub torso_depth: f64,
    /// Weight of surface voxels deep inside a cylinder (within `core_fraction`
    /// of its radius from the axis): beyond eq 8, they show the cylinder
    /// overlapping another part. 0 gives the paper's pure count.
    pub core_penalty: f64,
    pub core_fraction: f64,
    /// The core's weight in the arms' searches, re-acquisitions and
    /// shoulder refinements, in place of `core_penalty`. An arm hangs
    /// against the chest and side, whose surface lies within an arm
    /// cylinder's core wherever the shoulder is a little off (in the
    /// rendered walk, from a shoulder 39 mm off, the upper arm's direction
    /// of the frameset before, 2.5° from the truth, held 1 825 voxels but
    /// scored −274, its core full of the chest's side, and the arm swung
    /// 20° away for a frameset): at the torso's weight the arms left their
    /// true place for emptier air. Over the nine CMU sessions at 2: 27.9
    /// mm, p95 62.0, 274 lost framesets; at 1: 26.8 / 53.5 / 233; at 0.5:
    /// 26.1 / 52.6 / 198; at 0: 28.6 / 71.3 / 255. The root's search and
    /// the girdle's turn, which move the arms with the torso, score them
    /// at `core_penalty`. See [`TrackParams::core_weight`].
    pub arm_core_penalty: f64,
    pub fitness: Fitness,
    /// Half-width of the shell, as a fraction of the radius.
    pub shell_fraction: f64,
    /// The torso cylinder reaches below the root by this fraction of its
    /// length, over the pelvis (whose voxels would otherwise pull it down).
    pub pelvis_extension: f64,
    /// And stops this fraction of its length short of the breast joint,
    /// where the neck begins: the neck's surface lies within the torso's
    /// core, so a torso reaching the breast loses fit there and settles low
    /// (the whole body 17 mm low in the rendered walk at 0; the rendered
    /// neck starts 20 mm below the breast).
    pub torso_top_trim: f64,
    /// Weight of voxels another limb has explained (limbs fit in turn:
    /// legs, then arms, so a limb cannot take over another's voxels).
    pub claimed_weight: f64,
    /// How many of a limb's latest search scores its "recent median" (the
    /// reference of the collapse tests and re-acquisitions below) is taken
    /// over. Each frameset searches every limb twice (the two passes), so
    /// 150 is 75 framesets, 2.5 s at 30 Hz. Over 30 (15 framesets), a
    /// forearm coasting on a poor fit for a dozen framesets pulled its own
    /// median down until the collapse test no longer fired: on 32 CMU
    /// sessions (paper16) 150 took the lost framesets from 805 to 488 and
    /// the worst session's MPJPE from 37.0 to 29.4 mm (90: 439 and 39.3;
    /// 60: 638 and 67.2).
    pub limb_history_len: usize,
    /// A limb search whose eq 8 count falls under this fraction of the limb's
    /// recent median searches all directions around the joint.
    pub recover_fraction: f64,
    pub recover_directions: usize,
    /// A part fitted well in the frameset before (its last search scored
    /// at least `jump_good_fraction` of its recent median) has its
    /// all-round searches (alone, or as a chain's bone) look only within
    /// `max_jump_deg` of its direction there: in the CMU motions' truth no
    /// bone turns more than 34° between two framesets. Its score can still
    /// fall when another part's claims or the torso's exclusion hide its
    /// voxels, and an all-round search then takes whatever scores best
    /// elsewhere: in CMU 131_01 seed 3 (paper16) at pulse 146 the right
    /// elbow rests on the raised right thigh, whose claims hold the arm's
    /// lower voxels; the upper arm scored 435 (a third of its median of
    /// 1 360), and its all-round search took a direction 70° off, out
    /// sideways (the arm lost for pulses 146–156; with the limit, 148–155).
    /// A part that fitted poorly the frameset before may be anywhere, and
    /// is sought all round. The ordinary searches are not limited. 0 turns
    /// this off.
    pub max_jump_deg: f64,
    pub jump_good_fraction: f64,
    /// A two-bone chain (arm, leg) one of whose searches scored under this
    /// fraction of its recent median is re-acquired as a whole.
    pub chain_recover_fraction: f64,
    /// So is one whose search scored under this fraction of its best of the
    /// three searches before: a sudden loss, which the median would take
    /// many framesets to see.
    pub chain_drop_fraction: f64,
    /// An arm re-acquired after a collapse is also sought from its shoulder
    /// turned about the breast by each of these angles (up, down, forward,
    /// back), degrees: the shoulder is where the torso fit put it, and that
    /// can be off when the chest leans or twists.
    pub shoulder_shift_deg: Vec<f64>,
    /// A chain from a moved shoulder is taken only when it scores this many
    /// times the best chain from the shoulder where it was.
    pub shifted_start_margin: f64,
    /// The right leg (fitted after the left) is re-acquired as a chain, on
    /// the same evidence as after a collapse, when its thigh's or shank's
    /// axis comes within this fraction of the thinner radius of the left
    /// one's: two legs in one place. A leg that followed the other one in a
    /// fast kick stays on its voxels with a steady score, which the collapse
    /// tests (against the leg's own recent median) stop seeing; the true
    /// legs' axes stay 95 mm or more apart in the CMU sessions. 0 turns
    /// this off.
    pub leg_overlap_fraction: f64,
    /// The left thigh (fitted first, before the right leg claims its
    /// voxels) loses this fraction of its fit where its axis comes within
    /// `leg_overlap_fraction` of the thinner thigh radius of the right
    /// thigh as predicted (from the hips as fitted): a collapsed left
    /// thigh's all-round search otherwise takes a raised right thigh's
    /// voxels (CMU 131_03 seed 2, pulse 175, for six framesets). 0 turns
    /// this off.
    pub left_on_right_weight: f64,
    /// A limb's axis lies inside the visual hull (the hull holds the body):
    /// a candidate loses this fraction of its fit per unit of the fraction
    /// of its axis that falls outside the hull's occupied voxels.
    pub axis_outside_weight: f64,
    /// Nor does a limb pass through the torso: a candidate loses this
    /// fraction of its fit per unit of the fraction of its axis inside the
    /// torso's section shrunk to `torso_pierce_fraction` (a forearm
    /// coasting without evidence would otherwise fold into the chest).
    pub torso_pierce_weight: f64,
    pub torso_pierce_fraction: f64,
    /// Largest elbow flexion, degrees (the forearm folding onto the upper arm).
    pub max_elbow_flex_deg: f64,
    /// How hard the joints' flexion limits hold (the hip's 125°, the knee's
    /// 155°, the elbow's `max_elbow_flex_deg`, the neck's and the head's
    /// leans): a candidate bent past its limit loses this fraction of its
    /// fit per unit of cosine beyond it. At 40 a knee 1° past its limit
    /// loses 29 % of its fit and an elbow 1° past 135° 49 %: the limits are
    /// all but hard. At 5 (4–6 % a degree) a shank folded up onto its thigh
    /// in lab8's fat hull and stayed there for 25 framesets.
    pub joint_limit_weight: f64,
    /// A fit is tried again from the middle of the hull (see
    /// [`Tracker::track`]) when its fitness is under this fraction of the
    /// recent median, or its root this far (mm) from the hull's horizontal
    /// median.
    pub relocate_fraction: f64,
    pub relocate_mm: f64,
    /// Largest axial twist of the shoulders against the hips, degrees.
    pub max_torso_twist_deg: f64,
    /// A turn of the shoulders larger than this (degrees per frameset) read
    /// from the chest's slice is checked against the upper arms: the slice's
    /// turn, half of it or none, whichever the arms turned with the girdle
    /// fill best. Infinity trusts the slice.
    pub shoulder_check_deg: f64,
    /// Largest root displacement a prediction may propose per frameset, mm.
    pub max_root_step_mm: f64,
    /// Largest turn of a bone a prediction may propose per frameset, degrees.
    pub max_turn_deg: f64,
    /// The body's lowest joint rises at most this far above the hull's
    /// lowest voxel, mm (the hull is the body: when the feet leave the floor,
    /// the hull does too). Standing, the lowest joint (a toe) sits 20–90 mm
    /// above the sole.
    pub max_float_mm: f64,
    /// The spine points at the head (the head sphere, found alone near its
    /// prediction, is the torso's most reliable landmark): a torso direction
    /// more than `spine_head_tolerance_deg` from root→head loses this
    /// fraction of its fit per 10° beyond. 0 turns it off.
    pub spine_head_weight: f64,
    pub spine_head_tolerance_deg: f64,
    /// Largest lean of the neck from the spine, and of the head from the
    /// neck, degrees (the CMU dancer's reach 43° and 19°).
    pub max_neck_lean_deg: f64,
    pub max_head_tilt_deg: f64,
    /// The neck carries a solid head: a neck candidate loses this fraction
    /// of its fit per unit of the fraction of the head's ball, placed where
    /// that neck points (the neck's and head's lengths from the breast),
    /// that falls outside the hull's occupied voxels (15 sample points, see
    /// [`ball_outside`]). Without it the neck of a person leaning forward in
    /// a crouch folded down onto the chest's top, whose surface outscores the
    /// short neck's own, and the head followed it 150–280 mm off. 0 turns it
    /// off.
    pub neck_head_solid_weight: f64,
    /// The neck and head follow the head found alone on the hull (the
    /// ball whose shell holds the most surface voxels, see
    /// [`Tracker::find_head`]): after their own searches, the neck is
    /// re-aimed so that the head's centre lands on the found one, and that
    /// chain is taken when its eq 8 counts (neck plus head ball) exceed the
    /// searched chain's by this factor, within the neck's and head's limits.
    /// The searches alone start from the prediction and climb locally: in
    /// CMU 131_01 seed 1 (framesets 120–134, the dancer starting to crouch)
    /// the fitted head slid 80–280 mm off, down the chest, while the head
    /// found alone stayed within 40 mm of the truth. 0 turns it off.
    pub head_landmark_margin: f64,
    /// The shoulders are a rigid pair for the torso's fit, but a real
    /// shoulder rises, drops and moves forward and back with its arm (in
    /// the CMU dancer's truth it drops to 64 mm below the breast). After its
    /// arm's fit each shoulder is refined on its own: turned about the
    /// breast up and down and about the spine, in steps from this many
    /// degrees halving to `min_step_deg`, within `shoulder_refine_max_deg`
    /// of the girdle, the upper arm re-aimed at the fitted elbow and the
    /// forearm at the fitted hand; it is taken where the two fit best, less
    /// the searches' turning cost (5 % of the fit at 20°) and the elbow's
    /// flexion limit. 0 turns it off.
    pub shoulder_refine_step_deg: f64,
    pub shoulder_refine_max_deg: f64,
    /// A symmetric body fits its hull facing either way, and a fit that
    /// overshot a turn can settle facing backwards; its feet then point
    /// backwards from its pelvis (which a standing person's feet never do).
    /// After `flip_after` such framesets in a row the fit is tried turned
    /// half round about the spine, and the turned fit is taken when its feet
    /// point forwards and it explains at least `flip_margin` times the
    /// voxels. 0 turns it off.
    pub flip_after: u32,
    pub flip_margin: f64,
    /// How clearly the feet must point backwards: each foot's unit
    /// direction's forward component under `-flip_feet_margin` (the turned
    /// fit's two need only sum over 0). In the truth of the CMU sessions the
    /// two feet's components never sum under 0.30 (1.1 and more in the
    /// built-ins), and a fit facing the wrong way has both feet well
    /// backwards. Testing only their sum under 0, lab8's jumping jacks (legs
    /// spread, feet turned out) were turned round on sums of −0.29 and −0.39
    /// and the turned fit, its left and right swapped, taken (the hands
    /// 1.2 m off for five framesets); with the sum under −0.6, in CMU
    /// 131_01's side kick (one foot misfitted at −0.59, the other at −0.27)
    /// a wrong turn was.
    pub flip_feet_margin: f64,
    /// The root stays inside this box (the capture volume), mm.
    pub bounds_mm: Option<(DVec3, DVec3)>,
}

impl TrackParams {
    /// The weight of the surface voxels in `c`'s core where `c`'s own
    /// direction is sought: `arm_core_penalty` for the upper arms and
    /// forearms, `core_penalty` for every other part.
    pub fn core_weight(&self, c: Cylinder) -> f64 {
        match c {
            Cylinder::LUpperArm | Cylinder::LForearm | Cylinder::RUpperArm | Cylinder::RForearm => {
                self.arm_core_penalty
            }
            _ => self.core_penalty,
        }
    }
}

impl Default for TrackParams {
    fn default() -> Self {
        Self {
            predictor: PredictorKind::Gm11,
            window: 5,
            tolerance_mm: 5.0,
            step_deg: 10.0,
            min_step_deg: 0.6,
            root_step_mm: 16.0,
            exclude_torso: true,
            torso_width: 1.0,
            torso_depth: 1.0,
            core_penalty: 2.0,
            arm_core_penalty: 0.5,
            core_fraction: 0.6,
            fitness: Fitness::Shell,
            shell_fraction: 0.35,
            pelvis_extension: 0.15,
            torso_top_trim: 0.04,
            claimed_weight: 0.25,
            limb_history_len: 150,
            recover_fraction: 0.55,
            recover_directions: 400,
            max_jump_deg: 50.0,
            jump_good_fraction: 0.7,
            chain_recover_fraction: 0.35,
            chain_drop_fraction: 0.4,
            max_torso_twist_deg: 50.0,
            shoulder_check_deg: 8.0,
            shoulder_shift_deg: vec![12.0, 24.0],
            shifted_start_margin: 1.3,
            leg_overlap_fraction: 0.5,
            left_on_right_weight: 0.3,
            max_elbow_flex_deg: 135.0,
            joint_limit_weight: 40.0,
            axis_outside_weight: 1.0,
            torso_pierce_weight: 1.0,
            torso_pierce_fraction: 0.75,
            relocate_fraction: 0.7,
            relocate_mm: 150.0,
            max_root_step_mm: 120.0,
            max_turn_deg: 40.0,
            max_float_mm: 130.0,
            spine_head_weight: 0.5,
            spine_head_tolerance_deg: 5.0,
            max_neck_lean_deg: 70.0,
            max_head_tilt_deg: 45.0,
            neck_head_solid_weight: 2.0,
            head_landmark_margin: 1.2,
            shoulder_refine_step_deg: 4.0,
            shoulder_refine_max_deg: 12.0,
            flip_after: 2,
            flip_margin: 0.95,
            flip_feet_margin: 0.4,
            bounds_mm: None,
        }
    }
}

/// One frameset's result.
#[derive(Clone, Debug)]
pub struct TrackOutput {
    pub state: State,
    pub joints: JointPositions,
    /// The predicted state's joints (before the search): what Table I compares.
    pub predicted: JointPositions,
    /// Eq 8 per cylinder, in [`Cylinder::ALL`] order, and for the head sphere.
    pub fitness: [u32; 12],
    pub head_fitness: u32,
    /// The fit collapsed: searches are widened until it recovers.
    pub lost: bool,
}

/// A tracked person.
pub struct Tracker {
    params: TrackParams,
    profile: BodyProfile,
    state: State,
    /// Root x, y, z, then θ and ψ of joints 1..17.
    series: Vec<Series>,
    /// The buffers of the current search.
    sc: Scratch,
    /// One per start of a chain re-acquisition (searched in parallel).
    chain_scratch: Vec<Scratch>,
    root_probes: Vec<LocalPoints>,
    /// The points of `root_probes` the root search's small steps can reach.
    root_focus: Vec<LocalPoints>,
    /// Per hull surface voxel: explained by a limb already fitted this pass.
    claims: Vec<u8>,
    /// `claims` as it was before the chain being fitted (a leg's thigh and
    /// shank, an arm's upper arm and forearm) claimed anything: a chain's
    /// re-acquisition weighs only the other limbs' voxels down, not its own.
    claims_before_chain: Vec<u8>,
    /// Recent search scores per cylinder (oldest first).
    limb_history: [VecDeque<f64>; 12],
    /// Limb searches that fell back to an all-round search.
    pub recoveries: u64,
    /// Two-bone chains re-acquired all around their joint.
    pub chain_recoveries: u64,
    /// cos of the angle between each girdle's left half and the spine, as initialised.
    girdle_cos: [f64; 2],
    history: VecDeque<f64>,
    /// Room for the medians of the histories above.
    median_scratch: RefCell<Vec<f64>>,
    lost_frames: u32,
    widen: f64,
    /// The latest state whose fitness was near the recent median.
    last_good: State,
    /// Fits tried again from the hull's middle, and taken.
    pub relocations: u64,
    /// Fits tried turned half round, and taken.
    pub flips: u64,
    /// Framesets in a row whose fit's feet point backwards.
    backwards: u32,
    centre_scratch: (Vec<f32>, Vec<f32>),
    /// The current hull's lowest surface voxel, mm.
    hull_bottom_z: Option<f64>,
    /// The head centre found on the current hull (see [`Tracker::find_head`]).
    head_found: Option<DVec3>,
    /// Per cylinder: fitted well in the frameset before (see
    /// [`TrackParams::max_jump_deg`]).
    fitted_well: [bool; 12],
}

/// The buffers a search works in.
#[derive(Default)]
struct Scratch {
    /// The hull's surface points any candidate can reach.
    probe: LocalPoints,
    /// Every 4th point of `probe`, for the coarse stage of searches.
    probe_sub: LocalPoints,
    /// The points of `probe` a fine search step can reach.
    focus: std::cell::RefCell<LocalPoints>,
    /// Scratch for narrowing `focus` from itself.
    focus_spare: std::cell::RefCell<LocalPoints>,
    /// The chunk bounds of `probe_sub` in a direction search's coarse stage.
    coarse_bounds: std::cell::RefCell<ChunkBounds>,
    /// Chunk bounds of `probe_sub` and of a chain's points near its elbow,
    /// for the all-round searches of a recovery.
    sub_bounds: ChunkBounds,
    near_bounds: ChunkBounds,
}

/// The horizontal median of the hull's surface voxels (every 4th), mm;
/// `None` for an almost empty hull.
fn hull_centre_xy(hull: &Hull, scratch: &mut (Vec<f32>, Vec<f32>)) -> Option<glam::DVec2> {
    let (xs, ys) = scratch;
    xs.clear();
    ys.clear();
    for p in hull.surface_mm.iter().step_by(4) {
        xs.push(p.x);
        ys.push(p.y);
    }
    if xs.len() < 100 {
        return None;
    }
    let mid = xs.len() / 2;
    let x = *xs.select_nth_unstable_by(mid, f32::total_cmp).1;
    let y = *ys.select_nth_unstable_by(mid, f32::total_cmp).1;
    Some(glam::DVec2::new(x as f64, y as f64))
}

/// First of the three series (direction cosines x, y, z) of joint `j`.
fn series_index(j: Joint) -> usize {
    3 + 3 * (j.index() - 1)
}

/// Rotates `d` by the small angles (a, b) about two axes perpendicular to it.
fn tilt(d: DVec3, e1: DVec3, e2: DVec3, a: f64, b: f64) -> DVec3 {
    let rho = (a * a + b * b).sqrt();
    if rho < 1e-12 {
        return d;
    }
    let axis = (e1 * b - e2 * a).normalize();
    DQuat::from_axis_angle(axis, rho) * d
}

fn basis(d: DVec3) -> (DVec3, DVec3) {
    let e1 = d.any_orthonormal_vector();
    (e1, d.cross(e1))
}

impl Tracker {
    pub fn new(profile: BodyProfile, state: State, params: TrackParams) -> Self {
        // Root x, y, z, then each joint's direction (θ, ψ as a unit vector:
        // ψ is singular where a bone points straight up or down, and legs
        // hang near there, so the series follow the direction cosines).
        let mut series = Vec::with_capacity(3 + 3 * (JOINT_COUNT - 1));
        for _ in 0..3 + 3 * (JOINT_COUNT - 1) {
            series.push(Series::new(SeriesKind::Linear, params.window));
        }
        let spine = state.dir(Joint::Breast);
        let girdle_cos = [
            state.dir(Joint::LShoulder).dot(spine),
            state.dir(Joint::LHip).dot(spine),
        ];
        let mut t = Self {
            params,
            profile,
            state,
            series,
            sc: Scratch::default(),
            chain_scratch: Vec::new(),
            limb_history: Default::default(),
            recoveries: 0,
            chain_recoveries: 0,
            claims: Vec::new(),
            claims_before_chain: Vec::new(),
            root_probes: Vec::new(),
            root_focus: Vec::new(),
            girdle_cos: [0.0; 2],
            history: VecDeque::new(),
            median_scratch: RefCell::new(Vec::new()),
            lost_frames: 0,
            widen: 1.0,
            last_good: state,
            relocations: 0,
            flips: 0,
            backwards: 0,
            centre_scratch: Default::default(),
            hull_bottom_z: None,
            fitted_well: [false; 12],
            head_found: None,
        };
        t.girdle_cos = girdle_cos;
        t.push_state();
        t
    }

    /// Makes each girdle rigid again: left and right halves opposite, at the
    /// angle to the spine they had when initialised.
    fn fix_girdles(&self, s: &mut State) {
        let spine = s.dir(Joint::Breast);
        for (k, (l, r)) in [
            (Joint::LShoulder, Joint::RShoulder),
            (Joint::LHip, Joint::RHip),
        ]
        .into_iter()
        .enumerate()
        {
            let d = (s.dir(l) - s.dir(r)).normalize_or(s.dir(l));
            let perp = (d - spine * d.dot(spine)).normalize_or(spine.any_orthonormal_vector());
            let c = self.girdle_cos[k].clamp(-0.99, 0.99);
            let dl = perp * (1.0 - c * c).sqrt() + spine * c;
            s.set_dir(l, dl);
            s.set_dir(r, -(perp * (1.0 - c * c).sqrt()) + spine * c);
        }
    }

    /// Restarts tracking from a known state (the grey series restart too).
    pub fn reset(&mut self, state: State) {
        self.state = state;
        for series in &mut self.series {
            series.clear();
        }
        self.push_state();
    }

    pub fn profile(&self) -> &BodyProfile {
        &self.profile
    }

    pub fn state(&self) -> &State {
        &self.state
    }

    /// Framesets in a row on which the fit has collapsed (0 while it holds).
    pub fn lost_frames(&self) -> u32 {
        self.lost_frames
    }

    /// GM(1,1) fits that fell back to constant velocity, over all series.
    pub fn fallbacks(&self) -> u64 {
        self.series.iter().map(|s| s.fallbacks).sum()
    }

    fn push_state(&mut self) {
        let s = self.state;
        for k in 0..3 {
            self.series[k].push(s.root[k]);
        }
        for j in Joint::ALL.into_iter().skip(1) {
            let i = series_index(j);
            let d = s.dir(j);
            for k in 0..3 {
                self.series[i + k].push(d[k]);
            }
        }
    }

    /// Step 1: the predicted state, limited to what a body can do in one
    /// frameset (the root moves at most `max_root_step_mm`, a bone turns at
    /// most `max_turn_deg`): a grey model fed a bad fit must not run away.
    fn predict(&mut self) -> State {
        let mut p = self.predict_with(self.params.predictor);
        self.fix_girdles(&mut p);
        let last = self.state;
        let d = p.root - last.root;
        let max = self.params.max_root_step_mm;
        if d.length() > max {
            p.root = last.root + d.normalize() * max;
        }
        let max_turn = self.params.max_turn_deg.to_radians();
        for j in Joint::ALL.into_iter().skip(1) {
            let (a, b) = (last.dir(j), p.dir(j));
            let ang = a.dot(b).clamp(-1.0, 1.0).acos();
            if ang > max_turn {
                let axis = a.cross(b).normalize_or(a.any_orthonormal_vector());
                p.set_dir(j, DQuat::from_axis_angle(axis, max_turn) * a);
            }
        }
        p
    }

    /// The state a predictor would give for the next frameset (the report
    /// compares GM(1,1) against constant velocity on the same series).
    pub fn predict_with(&mut self, kind: PredictorKind) -> State {
        let mut p = self.state;
        for k in 0..3 {
            if let Some(v) = self.series[k].predict(kind) {
                p.root[k] = v;
            }
        }
        for j in Joint::ALL.into_iter().skip(1) {
            let i = series_index(j);
            let mut d = p.dir(j);
            for k in 0..3 {
                if let Some(v) = self.series[i + k].predict(kind) {
                    d[k] = v;
                }
            }
            if let Some(d) = d.try_normalize() {
                p.set_dir(j, d);
            }
        }
        p
    }

    /// The torso's elliptic section the arm and leg searches leave out,
    /// from `root` along `spine`, its width along `lateral` (a girdle's left
    /// half) made perpendicular to the spine; `None` when the exclusion is off.
    fn torso_section(&self, root: DVec3, spine: DVec3, lateral: DVec3) -> Option<Section> {
        if !self.params.exclude_torso {
            return None;
        }
        let r = self.profile.radius(Cylinder::Torso);
        let across = (lateral - spine * lateral.dot(spine)).normalize_or(basis(spine).0);
        let depth = spine.cross(across);
        let (a, b) = (r * self.params.torso_width, r * self.params.torso_depth);
        Some(Section {
            start: root.as_vec3(),
            axis: spine.as_vec3(),
            across: (across / a).as_vec3(),
            depth: (depth / b).as_vec3(),
        })
    }

    fn radius(&self, c: Cylinder) -> f64 {
        self.profile.radius(c) + self.params.tolerance_mm
    }

    /// Gathers the voxels any candidate of a cylinder can reach: within its
    /// radius plus `reach` of the segment from `a` to `b`.
    fn gather(
        &mut self,
        hull: &Hull,
        a: DVec3,
        b: DVec3,
        radius: f64,
        reach: f64,
        torso: Option<Section>,
    ) {
        let mut probe = std::mem::take(&mut self.sc.probe);
        gather_segment_weighted(
            &mut probe,
            hull,
            a,
            b,
            radius,
            reach,
            torso,
            1,
            &self.claims,
            self.params.claimed_weight as f32,
        );
        probe.subsample_into(4, &mut self.sc.probe_sub);
        self.sc.probe = probe;
    }

    /// The search objective: eq 8, less the core's voxels at `core_weight`.
    /// `r` includes the tolerance.
    fn score(&self, core_weight: f64, start: DVec3, dir: DVec3, len: f64, r: f64) -> (f64, u32) {
        score_on(
            &self.sc.probe,
            &self.params,
            core_weight,
            start,
            dir,
            len,
            r,
        )
    }
}

/// Gathers into `probe` the voxels within `radius + reach` of the segment
/// `a`–`b` (one in `stride`), except those inside the `torso` cylinder.
#[allow(clippy::too_many_arguments)]
fn gather_segment(
    probe: &mut LocalPoints,
    hull: &Hull,
    a: DVec3,
    b: DVec3,
    radius: f64,
    reach: f64,
    torso: Option<Section>,
    stride: usize,
) {
    gather_segment_weighted(probe, hull, a, b, radius, reach, torso, stride, &[], 1.0)
}

/// As [`gather_segment`], weighting claimed voxels.
#[allow(clippy::too_many_arguments)]
fn gather_segment_weighted(
    probe: &mut LocalPoints,
    hull: &Hull,
    a: DVec3,
    b: DVec3,
    radius: f64,
    reach: f64,
    torso: Option<Section>,
    stride: usize,
    claims: &[u8],
    claimed_weight: f32,
) {
    {
        let centre = (a + b) * 0.5;
        let half = (b - a).length() * 0.5;
        let seg = b - a;
        let len2 = seg.length_squared().max(1e-9);
        let lim = radius + reach;
        let lim2 = (lim * lim) as f32;
        let inv_len2 = (1.0 / len2) as f32;
        let cap = fitness::Capsule {
            a: a.as_vec3(),
            seg: seg.as_vec3(),
            inv_len2,
            lim2,
            torso,
        };
        // Only the blocks near the capsule: far fewer than its bounding
        // ball's for a tilted limb.
        probe.gather_capsule(
            hull,
            centre.as_vec3(),
            (half + lim) as f32,
            (a.as_vec3(), b.as_vec3(), lim as f32 + 1.0),
            stride,
            claims,
            claimed_weight,
            cap,
        );
    }
}

/// The fraction of the axis from `a` along `d` (`len` long) inside
/// `section` shrunk to `fraction` of its size, times `weight`.
pub fn axis_inside(
    section: &Section,
    fraction: f64,
    weight: f64,
    a: DVec3,
    d: DVec3,
    len: f64,
) -> f64 {
    if weight <= 0.0 || fraction <= 0.0 {
        return 0.0;
    }
    let k = (1.0 / fraction) as f32;
    let shrunk = Section {
        across: section.across * k,
        depth: section.depth * k,
        ..*section
    };
    let n = ((len / 25.0).ceil() as usize).clamp(3, 16);
    let inside = (0..n)
        .filter(|i| shrunk.contains((a + d * (len * (*i as f64 + 0.5) / n as f64)).as_vec3()))
        .count();
    weight * inside as f64 / n as f64
}

/// The weights of the axis penalties (a copy of the tracker's settings a
/// search's closures can hold).
#[derive(Clone, Copy)]
struct AxisWeights {
    outside: f64,
    pierce: f64,
    pierce_fraction: f64,
}

impl AxisWeights {
    fn of(params: &TrackParams) -> Self {
        Self {
            outside: params.axis_outside_weight,
            pierce: params.torso_pierce_weight,
            pierce_fraction: params.torso_pierce_fraction,
        }
    }

    /// [`axis_outside`] and, where a limb's search has a torso section,
    /// [`axis_inside`] it.
    fn penalty(self, hull: &Hull, torso: Option<Section>, a: DVec3, d: DVec3, len: f64) -> f64 {
        axis_outside(hull, self.outside, a, d, len)
            + torso.map_or(0.0, |t| {
                axis_inside(&t, self.pierce_fraction, self.pierce, a, d, len)
            })
    }
}

/// The fraction of the axis from `a` along `d` (`len` long) outside the
/// hull's occupied voxels (sampled about every 25 mm), times `weight`: the
/// penalty of [`TrackParams::axis_outside_weight`].
pub fn axis_outside(hull: &Hull, weight: f64, a: DVec3, d: DVec3, len: f64) -> f64 {
    if hull.grid.as_ref().filter(|_| weight > 0.0).is_none() {
        return 0.0;
    }
    let n = ((len / 25.0).ceil() as usize).clamp(3, 16);
    let out = (0..n)
        .filter(|k| {
            let p = a + d * (len * (*k as f64 + 0.5) / n as f64);
            !hull.occupied_at(p)
        })
        .count();
    weight * out as f64 / n as f64
}

/// The fraction of the ball at `c` of radius `r` outside the hull's occupied
/// voxels, times `weight`: sampled at its centre and 14 points half its
/// radius out (the six axes and the eight diagonals), so a ball inside a
/// solid part reads 0 even where the carving left a few tunnels through it.
pub fn ball_outside(hull: &Hull, weight: f64, c: DVec3, r: f64) -> f64 {
    if hull.grid.as_ref().filter(|_| weight > 0.0).is_none() {
        return 0.0;
    }
    let diagonal = 0.5 * r / 3f64.sqrt();
    let corners = (0..8).map(|i: u32| {
        let sign = |bit: u32| if i & bit == 0 { diagonal } else { -diagonal };
        DVec3::new(sign(1), sign(2), sign(4))
    });
    let out = std::iter::once(DVec3::ZERO)
        .chain(AXES.iter().map(|d| *d * 0.5 * r))
        .chain(corners)
        .filter(|off| !hull.occupied_at(c + *off))
        .count();
    weight * out as f64 / 15.0
}

/// The distance from a cylinder's axis (radius `r`, with the tolerance)
/// beyond which a voxel adds nothing to [`score_on`], mm.
fn contributing_radius(params: &TrackParams, r: f64) -> f64 {
    match params.fitness {
        Fitness::Count => r,
        Fitness::Shell => {
            let radius = r - params.tolerance_mm;
            let w = (radius * params.shell_fraction).max(2.0 * params.tolerance_mm);
            r.max(radius + w)
        }
    }
}

/// The search objective on a probe, and the eq 8 count. `r` includes the
/// tolerance; `core_weight` is the scored part's
/// [`TrackParams::core_weight`].
#[allow(clippy::too_many_arguments)]
fn score_on(
    probe: &LocalPoints,
    params: &TrackParams,
    core_weight: f64,
    start: DVec3,
    dir: DVec3,
    len: f64,
    r: f64,
) -> (f64, u32) {
    score_on_in(probe, None, params, core_weight, start, dir, len, r)
}

/// As [`score_on`], skipping the probe's chunks clear of the cylinder
/// (`bounds` from [`LocalPoints::bound_chunks`]): the same value, faster
/// when the cylinder covers little of the probe.
fn score_on_pruned(
    probe: &LocalPoints,
    bounds: &ChunkBounds,
    params: &TrackParams,
    core_weight: f64,
    start: DVec3,
    dir: DVec3,
    len: f64,
    r: f64,
) -> (f64, u32) {
    score_on_in(probe, Some(bounds), params, core_weight, start, dir, len, r)
}

fn score_on_in(
    probe: &LocalPoints,
    bounds: Option<&ChunkBounds>,
    params: &TrackParams,
    core_weight: f64,
    start: DVec3,
    dir: DVec3,
    len: f64,
    r: f64,
) -> (f64, u32) {
    let s = start.as_vec3() - probe.anchor;
    let radius = r - params.tolerance_mm;
    match params.fitness {
        Fitness::Count => {
            let core = (radius * params.core_fraction).max(0.0);
            let (n, c) =
                probe.count_cylinder_core(s, dir.as_vec3(), len as f32, r as f32, core as f32);
            (n as f64 - core_weight * c as f64, n)
        }
        Fitness::Shell => {
            let w = (radius * params.shell_fraction).max(2.0 * params.tolerance_mm);
            let (d, len, radius, w) = (dir.as_vec3(), len as f32, radius as f32, w as f32);
            let (cw, tol) = (core_weight as f32, params.tolerance_mm as f32);
            let (sc, n) = match bounds {
                Some(b) => probe.shell_score_pruned(b, s, d, len, radius, w, cw, tol),
                None => probe.shell_score(s, d, len, radius, w, cw, tol),
            };
            (sc as f64, n)
        }
    }
}

/// The objective a search maximises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fitness {
    /// Eq 8: voxels inside the cylinder (radius + tolerance), less the core penalty.
    Count,
    /// Voxels weighted by how close they lie to the cylinder's surface, less
    /// the core penalty: eq 8 restricted to a shell around the surface.
    Shell,
}

impl Tracker {
    /// Steps 2–3 for one cylinder: searches the cylinder rotation around the
    /// predicted direction and returns the best direction and its eq 8 count.
    /// `penalty` scores a candidate direction (0 when allowed).
    #[allow(clippy::too_many_arguments)]
    fn search_direction(
        &self,
        core_weight: f64,
        start: DVec3,
        pred: DVec3,
        len: f64,
        r: f64,
        ext: f64,
        alt: Option<DVec3>,
        penalty: Penalty,
    ) -> (DVec3, u32, f64) {
        search_direction_in(
            &self.params,
            core_weight,
            self.widen,
            &self.sc,
            start,
            pred,
            len,
            r,
            ext,
            alt,
            penalty,
        )
    }
}

/// [`Tracker::search_direction`] on the buffers `sc` (its probe gathered),
/// with the tracker's settings and search widening.
#[allow(clippy::too_many_arguments)]
fn search_direction_in(
    params: &TrackParams,
    core_weight: f64,
    widen: f64,
    sc: &Scratch,
    start: DVec3,
    pred: DVec3,
    len: f64,
    r: f64,
    ext: f64,
    alt: Option<DVec3>,
    penalty: Penalty,
) -> (DVec3, u32, f64) {
    let (e1, e2) = basis(pred);
    let step0 = (params.step_deg * widen).to_radians();
    let min_step = params.min_step_deg.to_radians();
    // Turning away from the prediction costs a little, relative to the
    // fit there: 5 % of it at 20° (ties and flat optima stay put).
    let cost = |reference: f64, a: f64, b: f64| {
        reference * 0.05 * (a * a + b * b) / 20f64.to_radians().powi(2)
    };
    // A candidate's objective, or (when its fit less the turning cost
    // already cannot beat `beat`) that upper bound: the penalty is ≥ 0, so
    // it could only lower it, and every caller takes a candidate only when
    // it beats `beat`.
    let eval_on = |probe: &LocalPoints,
                   bounds: Option<&ChunkBounds>,
                   reference: f64,
                   beat: f64,
                   a: f64,
                   b: f64| {
        let d = tilt(pred, e1, e2, a, b);
        let (sc, c) = score_on_in(
            probe,
            bounds,
            params,
            core_weight,
            start - d * ext,
            d,
            len + ext,
            r,
        );
        let bound = sc - cost(reference, a, b);
        if bound <= beat {
            return (bound, c, d);
        }
        (bound - reference * penalty(d), c, d)
    };
    // Coarse stage on the subsample: a ±2-step grid, and the direction
    // the bone had last time (a prediction can overshoot a reversal).
    // Each stage's reference: the predicted direction's fit on its probe.
    let reference_on = |probe: &LocalPoints| {
        let (sc, _) = score_on(
            probe,
            params,
            core_weight,
            start - pred * ext,
            pred,
            len + ext,
            r,
        );
        sc.abs().max(1.0)
    };
    let sub = &sc.probe_sub;
    let ref_sub = reference_on(sub);
    // Each coarse candidate covers a part of the subsample: its scores skip
    // the chunks clear of it (the same values).
    let mut sub_bounds = sc.coarse_bounds.borrow_mut();
    sub.bound_chunks(&mut sub_bounds);
    let mut coarse = (0.0, 0.0, f64::MIN);
    let mut consider = |a: f64, b: f64| {
        let e = eval_on(sub, Some(&sub_bounds), ref_sub, coarse.2, a, b);
        if e.0 > coarse.2 {
            coarse = (a, b, e.0);
        }
    };
    for i in -2..=2 {
        for k in -2..=2 {
            consider(i as f64 * step0, k as f64 * step0);
        }
    }
    if let Some(alt) = alt {
        let rho = pred.dot(alt).clamp(-1.0, 1.0).acos();
        if rho > 1e-3 && rho < 3.0 {
            let k = pred.cross(alt).normalize();
            consider(-rho * k.dot(e2), rho * k.dot(e1));
        }
    }
    drop(sub_bounds);
    // Fine stage on the full probe, halving the step.
    let reference = reference_on(&sc.probe);
    // Each round scores the best direction's four neighbours one step
    // away on the probe's points near them only (`focus`): the voxels
    // within reach of any direction within `bound` (a chord) of the focus
    // centre. A candidate outside it is scored on the whole probe, so the
    // narrowing never changes a score.
    let mut focus = sc.focus.borrow_mut();
    let outer = contributing_radius(params, r) + 1.0;
    let arm = len.max(ext);
    let mut centre: Option<(DVec3, f64)> = None;
    let covered = |centre: Option<(DVec3, f64)>, d: DVec3, margin: f64| {
        centre.is_some_and(|(c, bound)| (d - c).length() + margin <= bound)
    };
    // A new focus inside the old one (every direction it covers the old
    // covered too) is selected from the old focus, else from the probe.
    let mut spare = std::mem::take(&mut *sc.focus_spare.borrow_mut());
    let mut refocus = |focus: &mut LocalPoints, old: Option<(DVec3, f64)>, d: DVec3, bound: f64| {
        let s = (start - d * ext).as_vec3() - sc.probe.anchor;
        let e = (start + d * len).as_vec3() - sc.probe.anchor;
        let lim = (outer + arm * bound) as f32;
        if covered(old, d, bound) {
            std::mem::swap(focus, &mut spare);
            spare.select_near_segment(s, e, lim, focus);
        } else {
            sc.probe.select_near_segment(s, e, lim, focus);
        }
        Some((d, bound))
    };
    let eval = |focus: &LocalPoints, centre: Option<(DVec3, f64)>, beat: f64, a: f64, b: f64| {
        let d = tilt(pred, e1, e2, a, b);
        let probe = if covered(centre, d, 0.0) {
            focus
        } else {
            &sc.probe
        };
        eval_on(probe, None, reference, beat, a, b)
    };
    let first = eval(&focus, centre, f64::NEG_INFINITY, coarse.0, coarse.1);
    let mut best = (coarse.0, coarse.1, first);
    let mut step = step0 / 2.0;
    // A neighbour this stage has scored is not scored again.
    let mut seen = Seen::default();
    seen.insert([coarse.0, coarse.1, 0.0], step);
    while step >= min_step {
        // Every neighbour lies within `step` (an angle, so a longer chord
        // than any) of the best direction.
        let d = best.2.2;
        if !covered(centre, d, 1.1 * step) || centre.is_some_and(|(_, bound)| bound > 6.0 * step) {
            centre = refocus(&mut focus, centre, d, 3.0 * step);
        }
        let mut moved = false;
        for (i, k) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let (a, b) = (best.0 + i as f64 * step, best.1 + k as f64 * step);
            if !seen.insert([a, b, 0.0], step) {
                continue;
            }
            let e = eval(&focus, centre, best.2.0, a, b);
            if e.0 > best.2.0 {
                best = (a, b, e);
                moved = true;
            }
        }
        if !moved {
            step /= 2.0;
        }
    }
    *sc.focus_spare.borrow_mut() = spare;
    // Through the cylinder's own parameters (eqs 6–7), as the paper does.
    let (theta, psi) = crate::body::angles(best.2.2);
    let (alpha, beta) = cylinder_from_skeleton(theta, psi);
    let (theta, psi) = skeleton_from_cylinder(alpha, beta);
    (direction(theta, psi), best.2.1, best.2.0)
}

/// The points (a direction search's tilts `a`, `b` from the prediction in
/// rad, or the root search's translations in mm) one hill climb has scored;
/// past its capacity it records nothing more (a point is then scored again,
/// as without the record). None of them beats the climb's best: each lost
/// to it or was an earlier best it beat, so a neighbour among them (the way
/// back after a move, a coarser level's point) need not be scored again.
struct Seen {
    points: [[f64; 3]; 48],
    len: usize,
}

impl Default for Seen {
    fn default() -> Self {
        Self {
            points: [[0.0; 3]; 48],
            len: 0,
        }
    }
}

impl Seen {
    /// Records `p`; false when a recorded point lies within a millionth of
    /// `step` of it in every coordinate (the same grid point reached by
    /// another path: the sums differ in their last bits at most).
    fn insert(&mut self, p: [f64; 3], step: f64) -> bool {
        let tol = step * 1e-6;
        if self.points[..self.len]
            .iter()
            .any(|q| (0..3).all(|i| (q[i] - p[i]).abs() <= tol))
        {
            return false;
        }
        if self.len < self.points.len() {
            self.points[self.len] = p;
            self.len += 1;
        }
        true
    }
}

impl Tracker {
    /// One hierarchical pass (steps 2–4 for every joint, root first) from
    /// `pred`. The root is placed with the cylinders in `root_parts` (and the
    /// head); `scale` shrinks every search range (a refining pass).
    fn fit_pass(
        &mut self,
        hull: &Hull,
        pred: State,
        root_parts: &[Cylinder],
        scale: f64,
    ) -> (State, [u32; 12], u32) {
        let lengths = self.profile.lengths;
        let predicted = pred.positions(&lengths);
        let mut s = pred;
        let tol = self.params.tolerance_mm;
        let lw = self.params.joint_limit_weight;
        let saved_widen = self.widen;
        self.widen *= scale;
        self.claims.clear();
        self.claims.resize(hull.surface_count(), 0);
        let widen = self.widen;
        let mut fitness = [0u32; 12];
        let l = |j: Joint| lengths.get(j);

        // --- Root: the whole predicted body, translated (all 12 cylinders and
        // the head on a subsample: the legs and the head pin the height).
        let reach_root = self.params.root_step_mm * 4.0 * widen;
        let head_r = self.profile.head_radius + tol;
        let mut probes = std::mem::take(&mut self.root_probes);
        probes.resize_with(13, LocalPoints::default);
        for &c in root_parts {
            let a = predicted.get(c.parent()) - pred.dir(c.child()) * self.extension(c);
            gather_segment(
                &mut probes[c.index()],
                hull,
                a,
                predicted.get(c.child()),
                self.radius(c),
                reach_root,
                None,
                3,
            );
        }
        let head0 = predicted.get(Joint::Head);
        gather_segment(
            &mut probes[12],
            hull,
            head0,
            head0,
            head_r,
            reach_root,
            None,
            3,
        );
        let lowest = [Joint::LFoot, Joint::RFoot, Joint::LAnkle, Joint::RAnkle]
            .iter()
            .map(|j| predicted.get(*j).z)
            .fold(f64::MAX, f64::min);
        let lowest_joint = Joint::ALL
            .iter()
            .map(|j| predicted.get(*j).z)
            .fold(f64::MAX, f64::min);
        let float_limit = self
            .hull_bottom_z
            .map_or(f64::INFINITY, |z| z + self.params.max_float_mm);
        let floor_z = self.params.bounds_mm.map(|b| b.0.z).unwrap_or(f64::MIN);
        let part = |t: &Self, c: Cylinder, delta: DVec3| {
            let d = pred.dir(c.child());
            let e = t.extension(c);
            (
                predicted.get(c.parent()) + delta - d * e,
                d,
                l(c.child()) + e - t.trim(c),
            )
        };
        // Every part's core weighs the torso's here, the arms' too. (With
        // the arms at their own weight here: CMU 26.0 mm / p95 52.2 / 206
        // lost framesets; here and in the girdle's turn below: 27.4 / 54.0 /
        // 252; against 26.1 / 52.6 / 198 as it is.)
        let root_score = |t: &Self, probes: &[LocalPoints], delta: DVec3| -> f64 {
            let (mut sc, cw) = (0.0, t.params.core_penalty);
            for &c in root_parts {
                let (start, d, len) = part(t, c, delta);
                sc += score_on(
                    &probes[c.index()],
                    &t.params,
                    cw,
                    start,
                    d,
                    len,
                    t.radius(c),
                )
                .0;
            }
            let hc = (head0 + delta).as_vec3() - probes[12].anchor;
            sc += probes[12].count_sphere(hc, head_r as f32) as f64;
            // Feet do not go through the floor.
            let below = floor_z - (lowest + delta.z);
            if below > 0.0 {
                sc -= 10.0 * below;
            }
            // Nor float above the hull.
            let above = lowest_joint + delta.z - float_limit;
            if above > 0.0 {
                sc -= 10.0 * above;
            }
            sc
        };
        // Small steps score on each probe's points near the body translated
        // by the focus centre (within `bound` of it, all a candidate there
        // can touch), as the direction searches do; a candidate outside is
        // scored on the whole probes.
        let mut focus = std::mem::take(&mut self.root_focus);
        focus.resize_with(13, LocalPoints::default);
        let mut centre: Option<(DVec3, f64)> = None;
        let covered = |centre: Option<(DVec3, f64)>, d: DVec3, margin: f64| {
            centre.is_some_and(|(c, bound)| (d - c).length() + margin <= bound)
        };
        let mut delta = DVec3::ZERO;
        let mut best = root_score(self, &probes, delta);
        let mut step = self.params.root_step_mm * widen;
        // A neighbour the climb has scored is not scored again.
        let mut seen = Seen::default();
        seen.insert(delta.to_array(), step);
        while step >= 1.0 {
            if step <= 4.0
                && (!covered(centre, delta, 1.1 * step)
                    || centre.is_some_and(|(_, bound)| bound > 6.0 * step))
            {
                let bound = 3.0 * step;
                for &c in root_parts {
                    let (start, d, len) = part(self, c, delta);
                    let probe = &probes[c.index()];
                    let a = start.as_vec3() - probe.anchor;
                    let b = (start + d * len).as_vec3() - probe.anchor;
                    let lim = contributing_radius(&self.params, self.radius(c)) + bound + 1.0;
                    probe.select_near_segment(a, b, lim as f32, &mut focus[c.index()]);
                }
                let h = (head0 + delta).as_vec3() - probes[12].anchor;
                probes[12].select_near_segment(h, h, (head_r + bound + 1.0) as f32, &mut focus[12]);
                centre = Some((delta, bound));
            }
            let mut moved = false;
            for d in AXES {
                let cand = delta + d * step;
                if !seen.insert(cand.to_array(), step) {
                    continue;
                }
                let on = if covered(centre, cand, 0.0) {
                    &focus
                } else {
                    &probes
                };
                let sc = root_score(self, on, cand) - 1e-3 * cand.length();
                if sc > best {
                    best = sc;
                    delta = cand;
                    moved = true;
                }
            }
            if !moved {
                step /= 2.0;
            }
        }
        self.root_focus = focus;
        self.root_probes = probes;
        let mut root = pred.root + delta;
        if let Some((lo, hi)) = self.params.bounds_mm {
            root = root.clamp(lo, hi);
        }
        s.root = root;

        // --- Torso (breast), held towards the head.
        let head_axis = if self.params.spine_head_weight > 0.0 {
            let h = self.find_head(hull, head0 + (root - pred.root), head_r, reach_root);
            // Trusted only where a head can be: about the spine's and neck's
            // length from the root, near the predicted spine.
            let rest = l(Joint::Breast) + l(Joint::Neck) + l(Joint::Head);
            let dist = (h - root).length();
            (h - root).try_normalize().filter(|axis| {
                axis.angle_between(pred.dir(Joint::Breast)) < 30f64.to_radians()
                    && dist > 0.85 * rest
                    && dist < 1.1 * rest
            })
        } else {
            None
        };
        let (w_head, tol_head) = (
            self.params.spine_head_weight,
            self.params.spine_head_tolerance_deg.to_radians(),
        );
        let spine_head = move |d: DVec3| match head_axis {
            Some(axis) => {
                let beyond = d.angle_between(axis) - tol_head;
                if beyond > 0.0 {
                    w_head * beyond / 10f64.to_radians()
                } else {
                    0.0
                }
            }
            None => 0.0,
        };
        let (d, f) = self.search_limb_ext(
            hull,
            root,
            pred.dir(Joint::Breast),
            Some(self.state.dir(Joint::Breast)),
            l(Joint::Breast) - self.trim(Cylinder::Torso),
            Cylinder::Torso,
            self.extension(Cylinder::Torso),
            None,
            &spine_head,
        );
        s.set_dir(Joint::Breast, d);
        fitness[Cylinder::Torso.index()] = f;
        let spine = d;
        self.fix_girdles(&mut s);
        let pred = {
            // The girdles follow the torso before they twist.
            let mut p = pred;
            for j in [Joint::LShoulder, Joint::RShoulder, Joint::LHip, Joint::RHip] {
                p.set_dir(j, s.dir(j));
            }
            p
        };
        let torso_excl = self.torso_section(root, spine, pred.dir(Joint::LHip));

        // --- Hips: a rigid pair turning about the spine, to the pelvis's
        // widest axis, or fitted by the thighs when the pelvis is round. The
        // slice lies above the hip joints: at their level it cuts the tops
        // of the thighs too, whose line turns with the stride (the axis of
        // the CMU dancer's slice there was 10–15° off her hips).
        let reach = (l(Joint::LKnee) * (2.0 * self.params.step_deg * widen).to_radians().sin())
            .max(30.0)
            + 20.0;
        let (thigh_r, thigh_w) = (
            self.radius(Cylinder::LThigh),
            self.params.core_weight(Cylinder::LThigh),
        );
        let lt = l(Joint::Breast);
        let rt = self.profile.radius(Cylinder::Torso);
        if let Some(phi) = self.girdle_twist(
            hull,
            root + spine * 0.08 * lt,
            spine,
            0.06 * lt,
            1.6 * rt,
            pred.dir(Joint::LHip),
        ) {
            let q = DQuat::from_axis_angle(spine, phi);
            s.set_dir(Joint::LHip, q * pred.dir(Joint::LHip));
            s.set_dir(Joint::RHip, q * pred.dir(Joint::RHip));
        } else {
            let a = root;
            let b = root - DVec3::Z * l(Joint::LKnee);
            self.gather(
                hull,
                a + (a - b) * 0.1,
                b,
                thigh_r + l(Joint::LHip),
                reach,
                torso_excl,
            );
            let twist_score = |t: &Self, phi: f64| -> f64 {
                let q = DQuat::from_axis_angle(spine, phi);
                let mut sc = 0.0;
                for (hip, knee) in [(Joint::LHip, Joint::LKnee), (Joint::RHip, Joint::RKnee)] {
                    let hp = root + q * pred.dir(hip) * l(hip);
                    sc += t.score(thigh_w, hp, pred.dir(knee), l(knee), thigh_r).0;
                }
                sc - 0.01 * phi.to_degrees().powi(2)
            };
            let phi = search_1d(
                |phi| twist_score(self, phi),
                (4.0 * widen).to_radians(),
                0.5f64.to_radians(),
            );
            let q = DQuat::from_axis_angle(spine, phi);
            s.set_dir(Joint::LHip, q * pred.dir(Joint::LHip));
            s.set_dir(Joint::RHip, q * pred.dir(Joint::RHip));
        }
        let torso_excl = self.torso_section(root, spine, s.dir(Joint::LHip));
        let mut pos = s.positions(&lengths);
        let pelvis_fwd = pelvis_forward(&pos, spine);

        // --- Legs.
        for (hip, knee, ankle, foot, ct, cs, cf) in LEGS {
            let hp = pos.get(hip);
            let limit = hip_limit(spine, pelvis_fwd, lw);
            // The left thigh stays off the right one as predicted.
            let w_on_right = self.params.left_on_right_weight;
            let right_thigh = (ct == Cylinder::LThigh && w_on_right > 0.0)
                .then(|| (pos.get(Joint::RHip), pos.get(Joint::RKnee)));
            let thigh_r = self.radius(Cylinder::RThigh).min(self.radius(ct));
            let (near, thigh_len) = (self.params.leg_overlap_fraction * thigh_r, l(knee));
            let hip_limit = move |th: DVec3| {
                limit(th)
                    + right_thigh.map_or(0.0, |o| {
                        on_other_thigh((hp, th * thigh_len), o, near, w_on_right)
                    })
            };
            self.snapshot_claims();
            let (d, f) = self.search_limb(
                hull,
                hp,
                pred.dir(knee),
                Some(self.state.dir(knee)),
                l(knee),
                ct,
                torso_excl,
                &hip_limit,
            );
            s.set_dir(knee, d);
            fitness[ct.index()] = f;
            let kp = hp + d * l(knee);
            let thigh = d;
            let knee_pair = knee_limit(pelvis_fwd, lw);
            let knee_limit = move |sh: DVec3| knee_pair(thigh, sh);
            let (d, f) = self.search_limb(
                hull,
                kp,
                pred.dir(ankle),
                Some(self.state.dir(ankle)),
                l(ankle),
                cs,
                None,
                &knee_limit,
            );
            s.set_dir(ankle, d);
            fitness[cs.index()] = f;
            let overlap = ct == Cylinder::RThigh && {
                // The left leg as fitted this pass.
                let left = s.positions(&lengths);
                let (lh, lk, la) = (
                    left.get(Joint::LHip),
                    left.get(Joint::LKnee),
                    left.get(Joint::LAnkle),
                );
                let near = |a: (DVec3, DVec3), b: (DVec3, DVec3), r: f64| {
                    segment_distance(a, b) < self.params.leg_overlap_fraction * r
                };
                let (rt, rs) = (self.radius(ct), self.radius(cs));
                let (lt, ls) = (self.radius(Cylinder::LThigh), self.radius(Cylinder::LShank));
                near((hp, kp), (lh, lk), rt.min(lt))
                    || near((kp, kp + d * l(ankle)), (lk, la), rs.min(ls))
            };
            if (self.collapsed(ct) || self.collapsed(cs) || overlap)
                && let Some((_, u, w)) = self.recover_chain(
                    hull,
                    &[hp],
                    (thigh, d),
                    [(l(knee), ct), (l(ankle), cs)],
                    torso_excl,
                    &hip_limit,
                    &knee_pair,
                )
            {
                self.chain_recoveries += 1;
                s.set_dir(knee, u);
                s.set_dir(ankle, w);
                self.claim_chain(hull, hp, [(u, l(knee), ct), (w, l(ankle), cs)], torso_excl);
            }
            let kp = hp + s.dir(knee) * l(knee);
            let d = s.dir(ankle);
            let ap = kp + d * l(ankle);
            let shank = d;
            // The foot stays within 50° of square to the shank.
            let ankle_limit = move |ft: DVec3| {
                let c = ft.dot(shank);
                let lim = 50f64.to_radians().sin();
                if c.abs() > lim {
                    5.0 * (c.abs() - lim)
                } else {
                    0.0
                }
            };
            let (d, f) = self.search_limb(
                hull,
                ap,
                pred.dir(foot),
                Some(self.state.dir(foot)),
                l(foot),
                cf,
                None,
                &ankle_limit,
            );
            s.set_dir(foot, d);
            fitness[cf.index()] = f;
        }
        pos = s.positions(&lengths);

        // --- Neck and head.
        let bp = pos.get(Joint::Breast);
        // The neck leans at most `max_neck_lean_deg` from the spine, and
        // points at a solid head.
        let max_neck = self.params.max_neck_lean_deg;
        let (solid_w, head_reach, head_r0) = (
            self.params.neck_head_solid_weight,
            l(Joint::Neck) + l(Joint::Head),
            self.profile.head_radius,
        );
        let neck_limit = move |n: DVec3| {
            flex_limit(spine, n, max_neck, lw)
                + ball_outside(hull, solid_w, bp + n * head_reach, head_r0)
        };
        let (d, f) = self.search_limb(
            hull,
            bp,
            pred.dir(Joint::Neck),
            Some(self.state.dir(Joint::Neck)),
            l(Joint::Neck),
            Cylinder::Neck,
            None,
            &neck_limit,
        );
        s.set_dir(Joint::Neck, d);
        fitness[Cylinder::Neck.index()] = f;
        let np = bp + d * l(Joint::Neck);
        let head_len = l(Joint::Head);
        self.gather(
            hull,
            np,
            np + pred.dir(Joint::Head) * head_len,
            head_r,
            head_len + 20.0 * widen,
            None,
        );
        let head_score = |t: &Self, d: DVec3| {
            let c = (np + d * head_len).as_vec3() - t.sc.probe.anchor;
            t.sc.probe.count_sphere(c, head_r as f32)
        };
        let neck_dir = d;
        let max_tilt = self.params.max_head_tilt_deg;
        let head_ref = (head_score(self, pred.dir(Joint::Head)) as f64).max(1.0);
        let hd = search_sphere_dir(
            |d| head_score(self, d) as f64 - head_ref * flex_limit(neck_dir, d, max_tilt, lw),
            pred.dir(Joint::Head),
            (self.params.step_deg * 2.0 * widen).to_radians(),
            self.params.min_step_deg.to_radians(),
        );
        s.set_dir(Joint::Head, hd);
        let mut head_fitness = head_score(self, hd);
        let margin = self.params.head_landmark_margin;
        if let Some(h) = head_axis.and(self.head_found).filter(|_| margin > 0.0) {
            let neck_alt = neck_towards(bp, neck_dir, h, l(Joint::Neck), head_len);
            let np_alt = bp + neck_alt * l(Joint::Neck);
            let head_alt = (h - np_alt).normalize_or(neck_alt);
            // Within the limits, and the found ball mostly solid.
            let allowed = flex_limit(spine, neck_alt, max_neck, 1.0) == 0.0
                && flex_limit(neck_alt, head_alt, max_tilt, 1.0) == 0.0
                && ball_outside(hull, 1.0, h, head_r0) < 0.6;
            if allowed {
                self.gather(hull, h, h, head_r, 2.0, None);
                let centre = h.as_vec3() - self.sc.probe.anchor;
                let head_n = self.sc.probe.count_sphere(centre, head_r as f32);
                let rn = self.radius(Cylinder::Neck);
                let cw = self.params.core_weight(Cylinder::Neck);
                self.gather(hull, bp, np_alt, rn, 2.0, None);
                let neck_n = self.score(cw, bp, neck_alt, l(Joint::Neck), rn).1;
                let now = fitness[Cylinder::Neck.index()] + head_fitness;
                if (neck_n + head_n) as f64 > margin * now as f64 {
                    s.set_dir(Joint::Neck, neck_alt);
                    s.set_dir(Joint::Head, head_alt);
                    fitness[Cylinder::Neck.index()] = neck_n;
                    head_fitness = head_n;
                }
            }
        }

        // --- Shoulders: a rigid pair about the spine, to the chest's widest
        // axis, or fitted by the upper arms when the chest is round. A large
        // turn the slice proposes is checked against the upper arms: arms
        // near the chest (a forearm folded across it, an elbow at its side)
        // swing the slice's axis without the chest turning.
        let arm_r = self.radius(Cylinder::LUpperArm);
        let gather_arms = |t: &mut Self, extra: f64| {
            t.gather(
                hull,
                bp + pred.dir(Joint::LShoulder) * l(Joint::LShoulder),
                bp + pred.dir(Joint::RShoulder) * l(Joint::RShoulder),
                arm_r + l(Joint::LElbow),
                l(Joint::LElbow) * 0.5 + 40.0 * widen + extra,
                torso_excl,
            );
        };
        // The upper arms' eq 8 count with the girdle turned by `phi`, the
        // arms hanging as predicted or (`turn_arms`) turned with it; their
        // cores at the torso's weight, as in the root's search.
        let arms_score = |t: &Self, phi: f64, turn_arms: bool| -> f64 {
            let q = DQuat::from_axis_angle(spine, phi);
            let mut sc = 0.0;
            for (sh, el) in [
                (Joint::LShoulder, Joint::LElbow),
                (Joint::RShoulder, Joint::RElbow),
            ] {
                let p = bp + q * pred.dir(sh) * l(sh);
                let d = if turn_arms {
                    q * pred.dir(el)
                } else {
                    pred.dir(el)
                };
                sc += t.score(t.params.core_penalty, p, d, l(el), arm_r).0;
            }
            sc
        };
        let phi = match self.girdle_twist(
            hull,
            bp - spine * 0.15 * lt,
            spine,
            0.08 * lt,
            1.6 * rt,
            pred.dir(Joint::LShoulder),
        ) {
            Some(phi) if phi.abs() > self.params.shoulder_check_deg.to_radians() => {
                gather_arms(self, phi.abs() * l(Joint::LShoulder));
                checked_turn(phi, |c| arms_score(self, c, true))
            }
            Some(phi) => phi,
            None => {
                gather_arms(self, 0.0);
                search_1d(
                    |phi| arms_score(self, phi, false) - 0.01 * phi.to_degrees().powi(2),
                    (4.0 * widen).to_radians(),
                    0.5f64.to_radians(),
                )
            }
        };
        let q = DQuat::from_axis_angle(spine, phi);
        s.set_dir(Joint::LShoulder, q * pred.dir(Joint::LShoulder));
        s.set_dir(Joint::RShoulder, q * pred.dir(Joint::RShoulder));
        // The chest twists at most `max_torso_twist_deg` against the pelvis
        // (the spine's axial rotation): the shoulder line, whose slice is
        // symmetric, cannot flip left for right while the hips face on.
        let twist = twist_about(spine, s.dir(Joint::LHip), s.dir(Joint::LShoulder));
        let limit = self.params.max_torso_twist_deg.to_radians();
        if twist.abs() > limit {
            let q = DQuat::from_axis_angle(spine, twist.signum() * limit - twist);
            s.set_dir(Joint::LShoulder, q * s.dir(Joint::LShoulder));
            s.set_dir(Joint::RShoulder, q * s.dir(Joint::RShoulder));
        }
        let torso_excl = self.torso_section(root, spine, s.dir(Joint::LShoulder));
        pos = s.positions(&lengths);
        for (sh, el, ha, cu, cf) in ARMS {
            let sp = pos.get(sh);
            self.snapshot_claims();
            let (d, f) = self.search_limb(
                hull,
                sp,
                pred.dir(el),
                Some(self.state.dir(el)),
                l(el),
                cu,
                torso_excl,
                &|_| 0.0,
            );
            s.set_dir(el, d);
            fitness[cu.index()] = f;
            let ep = sp + d * l(el);
            let upper = d;
            // An elbow flexes at most `max_elbow_flex_deg` (a forearm cannot fold onto its upper arm).
            let max_elbow = self.params.max_elbow_flex_deg;
            let elbow_limit = move |fa: DVec3| flex_limit(upper, fa, max_elbow, lw);
            let (d, f) = self.search_limb(
                hull,
                ep,
                pred.dir(ha),
                Some(self.state.dir(ha)),
                l(ha),
                cf,
                torso_excl,
                &elbow_limit,
            );
            s.set_dir(ha, d);
            fitness[cf.index()] = f;
            if self.collapsed(cu) || self.collapsed(cf) {
                let elbow_pair = |up: DVec3, fa: DVec3| flex_limit(up, fa, max_elbow, lw);
                // The shoulder itself may be off (a chest twisted or
                // leaning more than the torso fit says): the chain is also
                // sought from the shoulder moved along the girdle's sphere.
                let bp = pos.get(Joint::Breast);
                let sd = s.dir(sh);
                let lift = spine.cross(sd).normalize_or(DVec3::X);
                let shoulder_dirs: Vec<DVec3> = std::iter::once(sd)
                    .chain(self.params.shoulder_shift_deg.iter().flat_map(|&deg| {
                        let a = deg.to_radians();
                        [
                            DQuat::from_axis_angle(lift, a) * sd,
                            DQuat::from_axis_angle(lift, -a) * sd,
                            DQuat::from_axis_angle(spine, a) * sd,
                            DQuat::from_axis_angle(spine, -a) * sd,
                        ]
                    }))
                    .collect();
                let starts: Vec<DVec3> = shoulder_dirs.iter().map(|d| bp + *d * l(sh)).collect();
                if let Some((k, u, w)) = self.recover_chain(
                    hull,
                    &starts,
                    (upper, d),
                    [(l(el), cu), (l(ha), cf)],
                    torso_excl,
                    &|_| 0.0,
                    &elbow_pair,
                ) {
                    self.chain_recoveries += 1;
                    s.set_dir(sh, shoulder_dirs[k]);
                    s.set_dir(el, u);
                    s.set_dir(ha, w);
                    let chain = [(u, l(el), cu), (w, l(ha), cf)];
                    self.claim_chain(hull, starts[k], chain, torso_excl);
                }
            }
            if let Some((d, u, f, nu, nf)) =
                self.refine_shoulder(hull, &s, (sh, el, ha), (cu, cf), torso_excl)
            {
                s.set_dir(sh, d);
                s.set_dir(el, u);
                s.set_dir(ha, f);
                fitness[cu.index()] = nu;
                fitness[cf.index()] = nf;
            }
        }

        self.widen = saved_widen;
        (s, fitness, head_fitness)
    }

    /// One shoulder refined on its own after its arm's fit (see
    /// [`TrackParams::shoulder_refine_step_deg`]): the shoulder's, elbow's
    /// and hand's new directions and the upper arm's and forearm's eq 8
    /// counts there, or `None` when the refinement is off. `torso` is the
    /// torso's section the arm searches leave out.
    pub fn refine_shoulder(
        &mut self,
        hull: &Hull,
        s: &State,
        (sh, el, ha): (Joint, Joint, Joint),
        (cu, cf): (Cylinder, Cylinder),
        torso: Option<Section>,
    ) -> Option<(DVec3, DVec3, DVec3, u32, u32)> {
        let step0 = self.params.shoulder_refine_step_deg.to_radians();
        if step0 <= 0.0 {
            return None;
        }
        let lengths = self.profile.lengths;
        let l = |j: Joint| lengths.get(j);
        let (spine, sd) = (s.dir(Joint::Breast), s.dir(sh));
        let lift = spine.cross(sd).normalize_or(DVec3::X);
        let bp = s.positions(&lengths).get(Joint::Breast);
        let elbow = bp + sd * l(sh) + s.dir(el) * l(el);
        let hand = elbow + s.dir(ha) * l(ha);
        let (ru, rf) = (self.radius(cu), self.radius(cf));
        let (wu, wf) = (self.params.core_weight(cu), self.params.core_weight(cf));
        let max_turn = self.params.shoulder_refine_max_deg.to_radians();
        // The arm's own voxels are claimed by now: the probe is gathered
        // unweighted, or the moved cylinders would prefer unclaimed surface.
        let mut probe = std::mem::take(&mut self.sc.probe);
        gather_segment(
            &mut probe,
            hull,
            bp + sd * l(sh),
            hand,
            ru.max(rf),
            max_turn * l(sh) + 20.0,
            torso,
            1,
        );
        self.sc.probe = probe;
        // Each bone covers a part of the probe: its scores skip the chunks
        // clear of it (the same values).
        let mut bounds = std::mem::take(&mut self.sc.near_bounds);
        self.sc.probe.bound_chunks(&mut bounds);
        // The shoulder turned `a` about spine × shoulder (positive lowers
        // it) and `b` about the spine; the upper arm re-aimed at the elbow,
        // the forearm at the hand.
        let arm = |a: f64, b: f64| {
            let d = DQuat::from_axis_angle(spine, b) * (DQuat::from_axis_angle(lift, a) * sd);
            let sp = bp + d * l(sh);
            let u = (elbow - sp).normalize_or(s.dir(el));
            let ep = sp + u * l(el);
            (d, sp, u, ep, (hand - ep).normalize_or(s.dir(ha)))
        };
        let fit = |t: &Self, a: f64, b: f64| {
            let (_, sp, u, ep, f) = arm(a, b);
            let score = |w, start, d, len, r| {
                score_on_pruned(&t.sc.probe, &bounds, &t.params, w, start, d, len, r)
            };
            let (su, nu) = score(wu, sp, u, l(el), ru);
            let (sf, nf) = score(wf, ep, f, l(ha), rf);
            (su + sf, nu, nf, u, f)
        };
        let reference = fit(self, 0.0, 0.0).0.abs().max(1.0);
        let (max_elbow, lw) = (
            self.params.max_elbow_flex_deg,
            self.params.joint_limit_weight,
        );
        let objective = |t: &Self, a: f64, b: f64| {
            if a.abs() > max_turn || b.abs() > max_turn {
                return f64::MIN;
            }
            let (sc, _, _, u, f) = fit(t, a, b);
            // The search's turning cost (5 % of the fit at 20°) and the elbow's limit.
            sc - reference * 0.05 * (a * a + b * b) / 20f64.to_radians().powi(2)
                - reference * flex_limit(u, f, max_elbow, lw)
        };
        let (a, b) = climb_2d(
            |a, b| objective(self, a, b),
            step0,
            self.params.min_step_deg.to_radians(),
        );
        let (_, nu, nf, u, f) = fit(self, a, b);
        self.sc.near_bounds = bounds;
        Some((arm(a, b).0, u, f, nu, nf))
    }

    /// The two passes of one fit from `start`: the root placed by the slow
    /// parts (torso, neck, head, thighs), then a refining pass from that
    /// result with every part.
    fn fit_from(&mut self, hull: &Hull, start: State) -> (State, [u32; 12], u32) {
        let core = [
            Cylinder::Torso,
            Cylinder::Neck,
            Cylinder::LThigh,
            Cylinder::RThigh,
        ];
        let (s1, _, _) = self.fit_pass(hull, start, &core, 1.0);
        self.fit_pass(hull, s1, &Cylinder::ALL, 0.5)
    }

    /// [`Self::fit_from`] a start other than the prediction (a relocation,
    /// a turn half round): a hypothesis of its own, whose parts are
    /// re-acquired all round, not only near the fit it would replace (see
    /// [`TrackParams::max_jump_deg`]).
    fn fit_afresh(&mut self, hull: &Hull, start: State) -> (State, [u32; 12], u32) {
        let kept = std::mem::take(&mut self.fitted_well);
        let fit = self.fit_from(hull, start);
        self.fitted_well = kept;
        fit
    }

    /// Tracks one frameset's hull: `fit_from` the prediction, tried
    /// again from elsewhere when it explains too little or faces backwards.
    pub fn track(&mut self, hull: &Hull) -> TrackOutput {
        self.hull_bottom_z = hull.surface_mm.iter().map(|p| p.z as f64).reduce(f64::min);
        for c in Cylinder::ALL {
            let h = &self.limb_history[c.index()];
            let good = self.params.jump_good_fraction * self.median(h);
            self.fitted_well[c.index()] = h.len() >= 6 && h.back().is_some_and(|&v| v >= good);
        }
        self.head_found = None;
        let lengths = self.profile.lengths;
        let pred = self.predict();
        let predicted = pred.positions(&lengths);
        let (mut s, mut fitness, mut head_fitness) = self.fit_from(hull, pred);
        let sum = |f: &[u32; 12], h: u32| f.iter().map(|v| *v as f64).sum::<f64>() + h as f64;
        let mut total = sum(&fitness, head_fitness);
        let reference = self.median(&self.history);
        // --- Relocation: a fit that explains too little, or whose root has
        // left the middle of the hull, is tried again: the last good pose,
        // moved to the hull's middle. Taken when it explains more.
        if self.history.len() >= 10
            && let Some(c) = hull_centre_xy(hull, &mut self.centre_scratch)
        {
            let off = (c - s.root.truncate()).length();
            let weak = total < self.params.relocate_fraction * reference;
            if weak || off > self.params.relocate_mm {
                // A try that is not taken leaves no trace (the limb
                // histories stay the first fit's).
                let kept = self.limb_history.clone();
                let mut start = self.last_good;
                start.root.x = c.x;
                start.root.y = c.y;
                let (c2, f2, h2) = self.fit_afresh(hull, start);
                let t2 = sum(&f2, h2);
                if t2 > total * 1.05 {
                    self.relocations += 1;
                    (s, fitness, head_fitness, total) = (c2, f2, h2, t2);
                } else {
                    self.limb_history = kept;
                }
            }
        }
        // --- Facing: a fit whose feet point backwards, turned half round
        // about the spine and refitted.
        let mut flipped = false;
        let margin = self.params.flip_feet_margin;
        self.backwards = if faces_backwards(&s, margin) {
            self.backwards + 1
        } else {
            0
        };
        if self.params.flip_after > 0 && self.backwards >= self.params.flip_after {
            self.backwards = 0;
            let kept = self.limb_history.clone();
            let q = DQuat::from_axis_angle(s.dir(Joint::Breast), PI);
            let mut start = s;
            for j in Joint::ALL.into_iter().skip(2) {
                start.set_dir(j, q * s.dir(j));
            }
            let (c2, f2, h2) = self.fit_afresh(hull, start);
            let t2 = sum(&f2, h2);
            if feet_forward(&c2).iter().sum::<f64>() > 0.0 && t2 >= total * self.params.flip_margin
            {
                self.flips += 1;
                flipped = true;
                (s, fitness, head_fitness, total) = (c2, f2, h2, t2);
            } else {
                self.limb_history = kept;
            }
        }
        // --- Step 5 and loss detection.
        self.state = s;
        if flipped {
            // The grey series would read the turn as a spin.
            for series in &mut self.series {
                series.clear();
            }
        }
        self.push_state();
        let lost = self.history.len() >= 10 && total < 0.5 * reference;
        if self.history.len() < 10 || total >= 0.8 * reference {
            self.last_good = s;
        }
        if lost {
            self.lost_frames += 1;
            self.widen = (1.0 + self.lost_frames as f64 * 0.5).min(3.0);
            // Do not extrapolate a failing fit: predict "stay" until it recovers.
            for series in &mut self.series {
                series.clear();
            }
            self.push_state();
        } else {
            self.lost_frames = 0;
            self.widen = 1.0;
            self.history.push_back(total);
            if self.history.len() > 60 {
                self.history.pop_front();
            }
        }
        TrackOutput {
            state: s,
            joints: s.positions(&lengths),
            predicted,
            fitness,
            head_fitness,
            lost,
        }
    }

    /// The twist about `spine` that turns `left` (a girdle's left half) onto
    /// the widest axis of the body's cross-section around `centre`
    /// (`half_height` thick, within `radius`): the principal axis of the
    /// slice's surface voxels. `None` when the slice is round or empty.
    fn girdle_twist(
        &mut self,
        hull: &Hull,
        centre: DVec3,
        spine: DVec3,
        half_height: f64,
        radius: f64,
        left: DVec3,
    ) -> Option<f64> {
        let (e1, e2) = basis(spine);
        self.sc
            .probe
            .gather_ball(hull, centre.as_vec3(), (half_height.hypot(radius)) as f32);
        let (mut sxx, mut sxy, mut syy, mut n) = (0.0, 0.0, 0.0, 0usize);
        for p in self.sc.probe.points() {
            let q = p.as_dvec3() - centre;
            if q.dot(spine).abs() > half_height {
                continue;
            }
            let (x, y) = (q.dot(e1), q.dot(e2));
            if x * x + y * y > radius * radius {
                continue;
            }
            sxx += x * x;
            sxy += x * y;
            syy += y * y;
            n += 1;
        }
        if n < 50 {
            return None;
        }
        let tr = sxx + syy;
        let det = sxx * syy - sxy * sxy;
        let disc = (tr * tr / 4.0 - det).max(0.0).sqrt();
        let (l1, l2) = (tr / 2.0 + disc, tr / 2.0 - disc);
        if l1 < 1.3 * l2.max(1e-9) {
            return None;
        }
        let ang = 0.5 * (2.0 * sxy).atan2(sxx - syy);
        let axis = e1 * ang.cos() + e2 * ang.sin();
        // The girdle's own lateral direction, perpendicular to the spine.
        let lat = (left - spine * left.dot(spine)).normalize_or(e1);
        let axis = if axis.dot(lat) < 0.0 { -axis } else { axis };
        let phi = lat.cross(axis).dot(spine).atan2(lat.dot(axis));
        let limit = (30.0 * self.widen).to_radians();
        (phi.abs() <= limit).then_some(phi)
    }

    /// Diagnostics: the score of one cylinder placed at `start` along `dir`,
    /// as its own search scores it (with and without the torso exclusion of
    /// the state's torso).
    pub fn limb_score(
        &mut self,
        hull: &Hull,
        state: &State,
        start: DVec3,
        dir: DVec3,
        cyl: Cylinder,
    ) -> (f64, f64) {
        let len = self.profile.length(cyl.child());
        let r = self.radius(cyl);
        let excl = self.torso_section(
            state.root,
            state.dir(Joint::Breast),
            state.dir(Joint::LShoulder),
        );
        self.gather(hull, start, start + dir * len, r, 10.0, excl);
        let w = self.params.core_weight(cyl);
        let a = self.score(w, start, dir, len, r).0;
        self.gather(hull, start, start + dir * len, r, 10.0, None);
        (a, self.score(w, start, dir, len, r).0)
    }

    /// Diagnostics: the per-part scores with the whole `state` shifted up by
    /// each of `dz`, each part as the root search scores it (the torso with
    /// its extension below the root and its trim below the breast).
    pub fn root_profile(&mut self, hull: &Hull, state: &State, dz: &[f64]) -> Vec<[f64; 13]> {
        let lengths = self.profile.lengths;
        let p = state.positions(&lengths);
        let mut probe = LocalPoints::default();
        let mut out = Vec::new();
        for z in dz {
            let mut row = [0.0; 13];
            for c in Cylinder::ALL {
                gather_segment(
                    &mut probe,
                    hull,
                    p.get(c.parent()),
                    p.get(c.child()),
                    self.radius(c),
                    80.0,
                    None,
                    1,
                );
                let d = DVec3::Z * *z;
                let e = self.extension(c);
                row[c.index()] = score_on(
                    &probe,
                    &self.params,
                    self.params.core_penalty,
                    p.get(c.parent()) + d - state.dir(c.child()) * e,
                    state.dir(c.child()),
                    lengths.get(c.child()) + e - self.trim(c),
                    self.radius(c),
                )
                .0;
            }
            let hr = self.profile.head_radius + self.params.tolerance_mm;
            gather_segment(
                &mut probe,
                hull,
                p.get(Joint::Head),
                p.get(Joint::Head),
                hr,
                80.0,
                None,
                1,
            );
            row[12] = probe.count_sphere(
                (p.get(Joint::Head) + DVec3::Z * *z).as_vec3() - probe.anchor,
                hr as f32,
            ) as f64;
            out.push(row);
        }
        out
    }

    /// The centre of the head sphere near `guess`: the ball of radius `r`
    /// whose shell holds the most surface voxels (less those deep inside),
    /// by a hill climb within `reach`.
    pub fn find_head(&mut self, hull: &Hull, guess: DVec3, r: f64, reach: f64) -> DVec3 {
        // A second pass on the same hull starts next to the first's answer,
        // which is then a maximum already.
        if let Some(found) = self.head_found
            && (found - guess).length() <= 0.25 * reach
        {
            return found;
        }
        let mut found = self.climb_to_head(hull, guess, r, reach);
        // Also from the last fitted head: a root that moved wrongly moves
        // the guess with it, and a climb from there can stop on the chest
        // or a shoulder. The higher shell score wins.
        let last = self.state.positions(&self.profile.lengths).get(Joint::Head);
        if (last - guess).length() >= 10.0 {
            let other = self.climb_to_head(hull, last, r, reach);
            if other.1 > found.1 {
                found = other;
            }
        }
        self.head_found = Some(found.0);
        found.0
    }

    /// The climb of [`Self::find_head`] from `guess`: the centre and its
    /// score on the full probe.
    fn climb_to_head(&mut self, hull: &Hull, guess: DVec3, r: f64, reach: f64) -> (DVec3, f64) {
        self.gather(hull, guess, guess, r, reach, None);
        // Voxels deep inside the ball are another part's (a hand, a
        // shoulder): the head's own surface lies on the ball's shell.
        let (core, w_core) = (
            (self.params.core_fraction * r) as f32,
            1.0 + self.params.core_penalty,
        );
        let count = |probe: &LocalPoints, c: DVec3| {
            let (ball, inner) =
                probe.count_ball_and_core(c.as_vec3() - probe.anchor, r as f32, core);
            ball as f64 - w_core * inner as f64
        };
        // Steps of 4 mm and more on the subsample, the finer on every point.
        let mut at = guess;
        let mut last = f64::MIN;
        let mut step = (reach / 4.0).max(2.0);
        for (probe, smallest) in [(&self.sc.probe_sub, 4.0), (&self.sc.probe, 1.0)] {
            let mut best = count(probe, at);
            // A neighbour scored on this probe is not scored again.
            let mut seen = Seen::default();
            seen.insert(at.to_array(), step);
            while step >= smallest {
                let mut moved = false;
                for d in AXES {
                    let c = at + d * step;
                    if (c - guess).length() > reach || !seen.insert(c.to_array(), step) {
                        continue;
                    }
                    let n = count(probe, c);
                    if n > best {
                        (best, at) = (n, c);
                        moved = true;
                    }
                }
                if !moved {
                    step /= 2.0;
                }
            }
            last = best;
        }
        (at, last)
    }

    /// How far a cylinder stops short of its child joint, mm.
    fn trim(&self, c: Cylinder) -> f64 {
        match c {
            Cylinder::Torso => self.params.torso_top_trim * self.profile.length(Joint::Breast),
            _ => 0.0,
        }
    }

    /// How far a cylinder reaches behind its parent joint, mm.
    fn extension(&self, c: Cylinder) -> f64 {
        match c {
            Cylinder::Torso => self.params.pelvis_extension * self.profile.length(Joint::Breast),
            _ => 0.0,
        }
    }

    /// Gathers a limb's probe and searches its direction.
    #[allow(clippy::too_many_arguments)]
    fn search_limb(
        &mut self,
        hull: &Hull,
        start: DVec3,
        pred: DVec3,
        last: Option<DVec3>,
        len: f64,
        cyl: Cylinder,
        exclude: Option<Section>,
        penalty: Penalty,
    ) -> (DVec3, u32) {
        self.search_limb_ext(hull, start, pred, last, len, cyl, 0.0, exclude, penalty)
    }

    /// As [`Self::search_limb`] for a cylinder reaching `ext` behind its start.
    #[allow(clippy::too_many_arguments)]
    fn search_limb_ext(
        &mut self,
        hull: &Hull,
        start: DVec3,
        pred: DVec3,
        last: Option<DVec3>,
        len: f64,
        cyl: Cylinder,
        ext: f64,
        exclude: Option<Section>,
        penalty: Penalty,
    ) -> (DVec3, u32) {
        let axis = AxisWeights::of(&self.params);
        let wrapped = |d: DVec3| penalty(d) + axis.penalty(hull, exclude, start, d, len);
        let penalty: Penalty = &wrapped;
        let (r, cw) = (self.radius(cyl), self.params.core_weight(cyl));
        let sweep = (2.5 * self.params.step_deg * self.widen)
            .to_radians()
            .min(PI / 2.0);
        let reach = (len + ext) * sweep.sin() + 10.0;
        self.gather(
            hull,
            start - pred * ext,
            start + pred * len,
            r,
            reach,
            exclude,
        );
        let (d, n, sc) = self.search_direction(cw, start, pred, len, r, ext, last, penalty);
        // A limb whose fit collapsed (its score under 55 % of its recent
        // median) is looked for all around its joint: a fast reversal can
        // leave the prediction's window.
        let typical = self.median(&self.limb_history[cyl.index()]);
        let recovered = self.limb_history[cyl.index()].len() >= 5
            && sc < self.params.recover_fraction * typical;
        if recovered {
            self.recoveries += 1;
            self.gather(hull, start, start, r, len + ext + 10.0, exclude);
            let mut best = (f64::MIN, d);
            let mut bounds = std::mem::take(&mut self.sc.sub_bounds);
            self.sc.probe_sub.bound_chunks(&mut bounds);
            let reach = self.jump_reach(cyl);
            for cand in all_round(cyl, self.params.recover_directions) {
                if !reach.holds(cand) {
                    continue;
                }
                let (sc, _) = score_on_pruned(
                    &self.sc.probe_sub,
                    &bounds,
                    &self.params,
                    cw,
                    start - cand * ext,
                    cand,
                    len + ext,
                    r,
                );
                // The penalty (≥ 0) can only lower a candidate that
                // already fails to beat the best.
                if sc <= best.0 {
                    continue;
                }
                let sc = sc - 4.0 * penalty(cand) * sc.abs().max(1.0) / 4.0;
                if sc > best.0 {
                    best = (sc, cand);
                }
            }
            self.sc.sub_bounds = bounds;
            let (d2, n2, sc2) =
                self.search_direction(cw, start, best.1, len, r, ext, Some(d), penalty);
            // Re-acquire only on evidence as strong as the limb usually
            // gives: a limb hidden in the torso coasts on its prediction.
            if sc2 > sc && sc2 >= self.params.recover_fraction * typical {
                self.push_limb(cyl, sc2);
                // The all-round probe holds every voxel the limb can claim.
                self.claim(hull, start, d2, len, r, cyl, exclude, true);
                return (d2, n2);
            }
        }
        self.push_limb(cyl, sc);
        // The search's probe holds the claimed voxels when the limb stayed
        // within its reach (the probe after a rejected recovery is all round).
        let kept = recovered || (d - pred).length() * len + 1.0 <= reach;
        self.claim(hull, start, d, len, r, cyl, exclude, kept);
        (d, n)
    }

    /// Marks the voxels a fitted limb explains (not the torso's or neck's,
    /// which arms and legs touch).
    #[allow(clippy::too_many_arguments)]
    fn claim(
        &mut self,
        hull: &Hull,
        start: DVec3,
        d: DVec3,
        len: f64,
        r: f64,
        cyl: Cylinder,
        exclude: Option<Section>,
        probe_holds_it: bool,
    ) {
        if matches!(cyl, Cylinder::Torso | Cylinder::Neck) || self.params.claimed_weight >= 1.0 {
            return;
        }
        if !probe_holds_it {
            self.gather(hull, start, start + d * len, r, 5.0, exclude);
        }
        let s = start.as_vec3() - self.sc.probe.anchor;
        let mut claims = std::mem::take(&mut self.claims);
        self.sc
            .probe
            .claim_cylinder(s, d.as_vec3(), len as f32, r as f32, &mut claims);
        self.claims = claims;
    }

    /// Whether the latest search of `cyl` scored under the recovery fraction
    /// of its recent median.
    fn collapsed(&self, cyl: Cylinder) -> bool {
        let h = &self.limb_history[cyl.index()];
        if h.len() < 6 {
            return false;
        }
        let n = h.len();
        let last = h[n - 1];
        let recent = h.range(n - 4..n - 1).copied().fold(f64::MIN, f64::max);
        last < self.params.chain_recover_fraction * self.median(h.range(..n - 1))
            || last < self.params.chain_drop_fraction * recent
    }

    /// The directions `cyl` may be re-acquired in this frameset (see
    /// [`TrackParams::max_jump_deg`]).
    fn jump_reach(&self, cyl: Cylinder) -> Cone {
        let max = self.params.max_jump_deg;
        if max > 0.0 && self.fitted_well[cyl.index()] {
            Cone {
                axis: self.state.dir(cyl.child()),
                cos: max.to_radians().cos(),
            }
        } else {
            Cone::ALL
        }
    }

    /// Re-acquires a two-bone chain (upper arm and forearm, thigh and shank)
    /// whose fit collapsed: from each of `starts` (the chain's current root
    /// joint first, then alternatives the girdle allows), the best few
    /// upper-bone directions all around it, each with its best lower bone,
    /// scored together. Returns the start's index and the pair when it
    /// explains more voxels than `current` (from `starts[0]`) does. The
    /// starts are searched in parallel (rayon), each in its own buffers, and
    /// compared in order: the same choice as one loop.
    #[allow(clippy::too_many_arguments)]
    fn recover_chain(
        &mut self,
        hull: &Hull,
        starts: &[DVec3],
        current: (DVec3, DVec3),
        bones: [(f64, Cylinder); 2],
        exclude: Option<Section>,
        pen_upper: Penalty,
        pen_lower: PairPenalty,
    ) -> Option<(usize, DVec3, DVec3)> {
        let [(l1, c1), (l2, c2)] = bones;
        let (r1, r2) = (self.radius(c1), self.radius(c2));
        let params = &self.params;
        let (w1, w2) = (params.core_weight(c1), params.core_weight(c2));
        // The penalties with the axis penalty, which needs the chain's start.
        let axis = AxisWeights::of(params);
        let upper_at =
            |start: DVec3, u: DVec3| pen_upper(u) + axis.penalty(hull, exclude, start, u, l1);
        let lower_at = |start: DVec3, u: DVec3, f: DVec3| {
            pen_lower(u, f) + axis.penalty(hull, exclude, start + u * l1, f, l2)
        };
        let total = |probe: &LocalPoints, start: DVec3, u: DVec3, f: DVec3| {
            let a = score_on(probe, params, w1, start, u, l1, r1).0;
            let b = score_on(probe, params, w2, start + u * l1, f, l2, r2).0;
            let s = a + b;
            s - (upper_at(start, u) + lower_at(start, u, f)) * s.abs().max(1.0)
        };
        // One set of buffers per rayon worker (each searches every
        // `workers`-th start in turn); a start's result does not depend on
        // which buffers held what before.
        let workers = rayon::current_num_threads().clamp(1, starts.len().max(1));
        let mut pool = std::mem::take(&mut self.chain_scratch);
        if pool.len() < workers {
            pool.resize_with(workers, Scratch::default);
        }
        let (widen, claims) = (self.widen, &self.claims_before_chain);
        let reach = [self.jump_reach(c1), self.jump_reach(c2)];
        let claimed_weight = params.claimed_weight as f32;
        // Per start: the score of `current` (first start only), then the
        // best chain and its score.
        let search = |sc: &mut Scratch, k: usize| {
            let start = starts[k];
            gather_segment_weighted(
                &mut sc.probe,
                hull,
                start,
                start,
                r1.max(r2),
                l1 + l2 + 10.0,
                exclude,
                1,
                claims,
                claimed_weight,
            );
            sc.probe.subsample_into(4, &mut sc.probe_sub);
            let now = if k == 0 {
                total(&sc.probe, start, current.0, current.1)
            } else {
                f64::MIN
            };
            let up = |u: DVec3| upper_at(start, u);
            let lo = |u: DVec3, f: DVec3| lower_at(start, u, f);
            let bones = [(l1, r1, w1), (l2, r2, w2)];
            let (u, f) = best_chain_in(params, widen, sc, start, bones, reach, &up, &lo);
            (now, total(&sc.probe, start, u, f), u, f)
        };
        let mut found: Vec<(usize, (f64, f64, DVec3, DVec3))> = pool[..workers]
            .par_iter_mut()
            .enumerate()
            .flat_map_iter(|(w, sc)| {
                (w..starts.len())
                    .step_by(workers)
                    .map(|k| (k, search(sc, k)))
                    .collect::<Vec<_>>()
            })
            .collect();
        found.sort_by_key(|x| x.0);
        let found: Vec<(f64, f64, DVec3, DVec3)> = found.into_iter().map(|x| x.1).collect();
        self.chain_scratch = pool;
        let now = found.first().map_or(f64::MIN, |x| x.0);
        let mut best: Option<(f64, usize, DVec3, DVec3)> = None;
        for (k, &(_, new, u, f)) in found.iter().enumerate() {
            // Moving the chain's root joint is a hypothesis of its own: it
            // has to explain clearly more than the chain from where it was.
            let margin = if k == 0 {
                1.0
            } else {
                self.params.shifted_start_margin
            };
            if best.is_none_or(|b| new > b.0 + (margin - 1.0) * b.0.abs()) {
                best = Some((new, k, u, f));
            }
        }
        let (new, k, u, f) = best?;
        let typical = self.median(&self.limb_history[c1.index()])
            + self.median(&self.limb_history[c2.index()]);
        (new > 1.3 * now.max(0.0) && new >= self.params.recover_fraction * typical)
            .then_some((k, u, f))
    }

    /// One leg of `s` (the right when `right`) re-acquired as after its
    /// collapse in a fit pass whose searches left it where `s` has it: the
    /// pass's claims hold that thigh's and shank's voxels only, as after
    /// the leg's own searches in a pass that fits the legs first, and the
    /// tracker's last frameset limits where a bone that fitted well there
    /// is sought (see [`TrackParams::max_jump_deg`]). The new thigh and
    /// shank directions, or `None` when no chain explains clearly more than
    /// the leg as it is.
    pub fn reacquire_leg(&mut self, hull: &Hull, s: &State, right: bool) -> Option<(DVec3, DVec3)> {
        let lengths = self.profile.lengths;
        let pos = s.positions(&lengths);
        let spine = s.dir(Joint::Breast);
        let pelvis_fwd = pelvis_forward(&pos, spine);
        let (hip, knee, ankle, _, ct, cs, _) = LEGS[usize::from(right)];
        let torso_excl = self.torso_section(pos.get(Joint::Root), spine, s.dir(Joint::LHip));
        self.claims.clear();
        self.claims.resize(hull.surface_count(), 0);
        self.snapshot_claims();
        let (hp, l1, l2) = (pos.get(hip), lengths.get(knee), lengths.get(ankle));
        let (u, w) = (s.dir(knee), s.dir(ankle));
        self.claim_chain(hull, hp, [(u, l1, ct), (w, l2, cs)], torso_excl);
        let lw = self.params.joint_limit_weight;
        self.recover_chain(
            hull,
            &[hp],
            (u, w),
            [(l1, ct), (l2, cs)],
            torso_excl,
            &hip_limit(spine, pelvis_fwd, lw),
            &knee_limit(pelvis_fwd, lw),
        )
        .map(|(_, u, w)| (u, w))
    }

    /// Keeps `claims` as it is before a chain's first search.
    fn snapshot_claims(&mut self) {
        self.claims_before_chain.clear();
        self.claims_before_chain.extend_from_slice(&self.claims);
    }

    /// Replaces a re-acquired chain's claims: back to `claims` before the
    /// chain, then the new bones' voxels (`(direction, length, cylinder)`,
    /// each starting where the one before ends) claimed.
    fn claim_chain(
        &mut self,
        hull: &Hull,
        start: DVec3,
        bones: [(DVec3, f64, Cylinder); 2],
        exclude: Option<Section>,
    ) {
        self.claims.copy_from_slice(&self.claims_before_chain);
        let mut a = start;
        for (d, len, cyl) in bones {
            let r = self.radius(cyl);
            self.claim(hull, a, d, len, r, cyl, exclude, false);
            a += d * len;
        }
    }

    fn push_limb(&mut self, cyl: Cylinder, score: f64) {
        let h = &mut self.limb_history[cyl.index()];
        h.push_back(score);
        if h.len() > self.params.limb_history_len.max(1) {
            h.pop_front();
        }
    }

    /// [`median_in`] this tracker's scratch.
    fn median<'a>(&self, v: impl IntoIterator<Item = &'a f64>) -> f64 {
        median_in(v, &mut self.median_scratch.borrow_mut())
    }
}

/// The best chain from `start` on the probe gathered in `sc`: coarse
/// directions all around (within each bone's `reach`), then refined.
/// `bones`: length, radius (with the tolerance) and core weight of the
/// upper and lower bone.
#[allow(clippy::too_many_arguments)]
fn best_chain_in(
    params: &TrackParams,
    widen: f64,
    sc: &mut Scratch,
    start: DVec3,
    bones: [(f64, f64, f64); 2],
    reach: [Cone; 2],
    pen_upper: Penalty,
    pen_lower: PairPenalty,
) -> (DVec3, DVec3) {
    let [(l1, r1, w1), (l2, r2, w2)] = bones;
    let n = params.recover_directions / 2;
    let (mut bounds, mut near_bounds) = (
        std::mem::take(&mut sc.sub_bounds),
        std::mem::take(&mut sc.near_bounds),
    );
    sc.probe_sub.bound_chunks(&mut bounds);
    let mut ups: Vec<(f64, DVec3)> = fibonacci_sphere(n)
        .filter(|u| reach[0].holds(*u))
        .map(|u| {
            let s = score_on_pruned(&sc.probe_sub, &bounds, params, w1, start, u, l1, r1).0;
            (s - pen_upper(u) * s.abs().max(1.0), u)
        })
        .collect();
    ups.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut picked: Vec<DVec3> = Vec::new();
    for (_, u) in &ups {
        if picked.iter().all(|p| p.dot(*u) < 0.96) {
            picked.push(*u);
        }
        if picked.len() == 6 {
            break;
        }
    }
    // Each upper bone is scored once; its lower bones only on the
    // subsample's points within reach of its far end (all they can touch).
    let mut best = (f64::MIN, DVec3::Z, DVec3::Z);
    let reach2 = l2 + contributing_radius(params, r2) + 1.0;
    let mut near = std::mem::take(&mut *sc.focus.borrow_mut());
    for u in picked {
        let a = score_on_pruned(&sc.probe_sub, &bounds, params, w1, start, u, l1, r1).0;
        let upper_penalty = pen_upper(u);
        let elbow = start + u * l1;
        let e = elbow.as_vec3() - sc.probe_sub.anchor;
        sc.probe_sub
            .select_near_segment(e, e, reach2 as f32, &mut near);
        near.bound_chunks(&mut near_bounds);
        for f in fibonacci_sphere(n).filter(|f| reach[1].holds(*f)) {
            let b = score_on_pruned(&near, &near_bounds, params, w2, elbow, f, l2, r2).0;
            let s = a + b;
            // The penalties (≥ 0) can only lower a chain that already loses.
            if s <= best.0 {
                continue;
            }
            let v = s - (upper_penalty + pen_lower(u, f)) * s.abs().max(1.0);
            if v > best.0 {
                best = (v, u, f);
            }
        }
    }
    *sc.focus.borrow_mut() = near;
    (sc.sub_bounds, sc.near_bounds) = (bounds, near_bounds);
    let (_, u, f) = best;
    let (u, _, _) = search_direction_in(
        params, w1, widen, sc, start, u, l1, r1, 0.0, None, pen_upper,
    );
    let elbow = start + u * l1;
    let (f, _, _) = search_direction_in(params, w2, widen, sc, elbow, f, l2, r2, 0.0, None, &|d| {
        pen_lower(u, d)
    });
    (u, f)
}

/// The neck's direction from the breast `bp` that puts the head's centre
/// (`head_len` beyond the neck's end) on `head`: of the circle of such
/// directions, the one nearest `neck` (the direction straight at `head`
/// when it is out of reach).
fn neck_towards(bp: DVec3, neck: DVec3, head: DVec3, neck_len: f64, head_len: f64) -> DVec3 {
    let v = head - bp;
    let dist = v.length().max(1e-6);
    let e = v / dist;
    // The angle at the breast between the neck and the line to the head
    // (law of cosines), clamped where the head is out of reach.
    let cos_a = ((neck_len * neck_len + dist * dist - head_len * head_len)
        / (2.0 * neck_len * dist))
        .clamp(-1.0, 1.0);
    let sin_a = (1.0 - cos_a * cos_a).sqrt();
    let side = (neck - e * neck.dot(e)).normalize_or(basis(e).0);
    e * cos_a + side * sin_a
}

/// The pelvis's forward direction: left hip minus right hip, crossed with
/// the spine (for the hip's and knee's limits).
fn pelvis_forward(pos: &JointPositions, spine: DVec3) -> DVec3 {
    (pos.get(Joint::LHip) - pos.get(Joint::RHip))
        .cross(spine)
        .normalize_or(DVec3::X)
}

/// A thigh flexes at most 125° from hanging along the spine, and extends
/// backwards at most 35° (`pelvis_fwd`: the pelvis's forward direction).
fn hip_limit(spine: DVec3, pelvis_fwd: DVec3, lw: f64) -> impl Fn(DVec3) -> f64 + Copy {
    move |th: DVec3| {
        let back = (-th.dot(pelvis_fwd)).atan2(-th.dot(spine));
        let ext = if back > 35f64.to_radians() {
            3.0 * (back - 35f64.to_radians())
        } else {
            0.0
        };
        ext + flex_limit(-spine, th, 125.0, lw)
    }
}

/// A knee bends backwards only, and at most 155°, for a thigh and shank
/// direction (penalties relative to the fit).
fn knee_limit(pelvis_fwd: DVec3, lw: f64) -> impl Fn(DVec3, DVec3) -> f64 + Copy {
    move |th: DVec3, sh: DVec3| {
        let fwd = (sh - th).dot(pelvis_fwd);
        let forward = if fwd > 0.15 { 4.0 * (fwd - 0.15) } else { 0.0 };
        forward + flex_limit(th, sh, 155.0, lw)
    }
}

/// `weight` when the thigh from `hip` along `thigh` (the vector to its
/// knee) comes within `near` of the other thigh's axis (`other`: its hip
/// and knee), else 0.
fn on_other_thigh(
    (hip, thigh): (DVec3, DVec3),
    other: (DVec3, DVec3),
    near: f64,
    weight: f64,
) -> f64 {
    if segment_distance((hip, hip + thigh), other) < near {
        weight
    } else {
        0.0
    }
}

/// Of a girdle's measured turn `phi`, half of it and none, the one `score`
/// rates highest; ties keep the larger turn (the measurement's).
fn checked_turn(phi: f64, mut score: impl FnMut(f64) -> f64) -> f64 {
    let mut best = (f64::MIN, phi);
    for c in [phi, 0.5 * phi, 0.0] {
        let v = score(c);
        if v > best.0 {
            best = (v, c);
        }
    }
    best.1
}

/// The signed angle about `axis` from `a` to `b`, both projected onto the
/// plane perpendicular to `axis`, radians.
fn twist_about(axis: DVec3, a: DVec3, b: DVec3) -> f64 {
    let pa = a - axis * a.dot(axis);
    let pb = b - axis * b.dot(axis);
    pa.cross(pb).dot(axis).atan2(pa.dot(pb))
}

/// Penalty (a fraction of the fit) for bending `child` more than `max_deg`
/// away from `parent`'s direction: `weight` per unit of cosine beyond it.
fn flex_limit(parent: DVec3, child: DVec3, max_deg: f64, weight: f64) -> f64 {
    let c = parent.dot(child);
    let lim = max_deg.to_radians().cos();
    if c < lim { weight * (lim - c) } else { 0.0 }
}

/// Whether both feet of `s` point backwards from its pelvis, each by more
/// than `margin` (see [`TrackParams::flip_feet_margin`]).
fn faces_backwards(s: &State, margin: f64) -> bool {
    feet_forward(s).iter().all(|f| *f < -margin)
}

/// How far each foot of `s` (left, right) points forwards from its pelvis:
/// its unit direction's forward component (−1 to 1).
fn feet_forward(s: &State) -> [f64; 2] {
    let fwd = (s.dir(Joint::LHip) - s.dir(Joint::RHip))
        .cross(s.dir(Joint::Breast))
        .normalize_or(DVec3::X);
    [s.dir(Joint::LFoot).dot(fwd), s.dir(Joint::RFoot).dot(fwd)]
}

/// The unit directions within an angle of an axis.
#[derive(Clone, Copy, Debug)]
struct Cone {
    axis: DVec3,
    /// The cosine of the angle.
    cos: f64,
}

impl Cone {
    /// Every direction.
    const ALL: Cone = Cone {
        axis: DVec3::Z,
        cos: -1.0,
    };

    fn holds(&self, d: DVec3) -> bool {
        d.dot(self.axis) >= self.cos
    }
}

/// The directions a collapsed limb's all-round search tries: `n` spread
/// over the sphere, the torso's only those above the horizontal (a root
/// drifted too high fits a crouching body below it with the spine upside
/// down: CMU 131_01 through lab8, seed 1, pulse 159, the knees 1 066 mm up).
fn all_round(cyl: Cylinder, n: usize) -> impl Iterator<Item = DVec3> {
    fibonacci_sphere(n).filter(move |d| cyl != Cylinder::Torso || d.z >= 0.0)
}

/// `n` directions spread evenly over the sphere (a Fibonacci lattice).
fn fibonacci_sphere(n: usize) -> impl Iterator<Item = DVec3> {
    let golden = PI * (3.0 - 5f64.sqrt());
    (0..n).map(move |i| {
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
        let r = (1.0 - z * z).sqrt();
        let a = golden * i as f64;
        DVec3::new(r * a.cos(), r * a.sin(), z)
    })
}

/// The shortest distance between the segments `a` and `b` (each from its
/// first point to its second; either may be a point).
fn segment_distance(a: (DVec3, DVec3), b: (DVec3, DVec3)) -> f64 {
    let (u, v, w) = (a.1 - a.0, b.1 - b.0, a.0 - b.0);
    let (uu, vv, uv, uw, vw) = (u.dot(u), v.dot(v), u.dot(v), u.dot(w), v.dot(w));
    let tiny = 1e-12;
    // Parameters along `a` (s) and `b` (t) of the closest points.
    let (s, t) = if uu <= tiny && vv <= tiny {
        (0.0, 0.0)
    } else if uu <= tiny {
        (0.0, (vw / vv).clamp(0.0, 1.0))
    } else if vv <= tiny {
        ((-uw / uu).clamp(0.0, 1.0), 0.0)
    } else {
        // The lines' closest points (any point of `a` when parallel), then
        // each clamped to its segment in turn.
        let den = uu * vv - uv * uv;
        let s = if den > tiny * uu * vv {
            ((uv * vw - vv * uw) / den).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let t = (uv * s + vw) / vv;
        if (0.0..=1.0).contains(&t) {
            (s, t)
        } else {
            let t = t.clamp(0.0, 1.0);
            (((uv * t - uw) / uu).clamp(0.0, 1.0), t)
        }
    };
    ((a.0 + u * s) - (b.0 + v * t)).length()
}

/// The median of `v` (the upper of the two middle values of an even count;
/// 0 when empty), selected in `scratch`, which keeps its room from call to
/// call: the value a full sort puts at index `len / 2`, with no allocation
/// once the scratch has grown to the longest history.
fn median_in<'a>(v: impl IntoIterator<Item = &'a f64>, scratch: &mut Vec<f64>) -> f64 {
    scratch.clear();
    scratch.extend(v);
    if scratch.is_empty() {
        return 0.0;
    }
    let mid = scratch.len() / 2;
    *scratch.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// Maximises `f` over an angle: a grid of ±4 steps, then halving steps.
fn search_1d(f: impl Fn(f64) -> f64, step0: f64, min_step: f64) -> f64 {
    let mut best = (0.0, f(0.0));
    for i in -4..=4 {
        if i == 0 {
            continue;
        }
        let x = i as f64 * step0;
        let v = f(x);
        if v > best.1 {
            best = (x, v);
        }
    }
    let mut step = step0 / 2.0;
    let mut seen = Seen::default();
    for i in -4..=4 {
        seen.insert([i as f64 * step0, 0.0, 0.0], step);
    }
    while step >= min_step {
        let mut moved = false;
        for x in [best.0 + step, best.0 - step] {
            if !seen.insert([x, 0.0, 0.0], step) {
                continue;
            }
            let v = f(x);
            if v > best.1 {
                best = (x, v);
                moved = true;
            }
        }
        if !moved {
            step /= 2.0;
        }
    }
    best.0
}

/// Maximises `f` over directions near `pred` (pattern search on the tangent plane).
fn search_sphere_dir(f: impl Fn(DVec3) -> f64, pred: DVec3, step0: f64, min_step: f64) -> DVec3 {
    let (e1, e2) = basis(pred);
    let (a, b) = climb_2d(
        |a, b| f(tilt(pred, e1, e2, a, b)) - 0.001 * (a * a + b * b) * (180.0 / PI).powi(2),
        step0,
        min_step,
    );
    tilt(pred, e1, e2, a, b)
}

/// A hill climb of `f` over two angles from (0, 0): each round tries the
/// four neighbours one `step` away (those not tried before), moves to the
/// best that beats the current value, and halves the step when none does,
/// down to `min_step`.
fn climb_2d(f: impl Fn(f64, f64) -> f64, step0: f64, min_step: f64) -> (f64, f64) {
    let mut best = (0.0, 0.0, f(0.0, 0.0));
    let mut step = step0;
    let mut seen = Seen::default();
    seen.insert([0.0; 3], step);
    while step >= min_step {
        let mut moved = false;
        for (i, k) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
            let (a, b) = (best.0 + i * step, best.1 + k * step);
            if !seen.insert([a, b, 0.0], step) {
                continue;
            }
            let v = f(a, b);
            if v > best.2 {
                best = (a, b, v);
                moved = true;
            }
        }
        if !moved {
            step /= 2.0;
        }
    }
    (best.0, best.1)
}

#[cfg(test)]
mod tests {
    use super::{
        all_round, checked_turn, climb_2d, faces_backwards, feet_forward, flex_limit, median_in,
        neck_towards, on_other_thigh, search_1d, segment_distance,
    };
    use crate::body::{Cylinder, State};
    use glam::DVec3;
    use voxcap_core::skeleton::Joint;

    /// A body facing +x (left hip towards +y, spine up) whose feet point
    /// `left` and `right` degrees from forwards, turned outwards about the
    /// vertical.
    fn standing(left_deg: f64, right_deg: f64) -> State {
        let mut s = State::from_positions(&Default::default());
        s.set_dir(Joint::Breast, DVec3::Z);
        s.set_dir(Joint::LHip, DVec3::Y);
        s.set_dir(Joint::RHip, -DVec3::Y);
        let foot = |deg: f64, side: f64| {
            let a = deg.to_radians();
            DVec3::new(a.cos(), side * a.sin(), -0.2).normalize()
        };
        s.set_dir(Joint::LFoot, foot(left_deg, 1.0));
        s.set_dir(Joint::RFoot, foot(right_deg, -1.0));
        s
    }

    /// Feet square to the front give each a forward component of cos 0 less
    /// the tilt; a fit facing the wrong way has both well backwards; feet
    /// turned out past square (lab8's jumping jacks) or one foot misfitted
    /// (a kick) are not a fit facing backwards.
    #[test]
    fn the_facing_test_wants_both_feet_clearly_backwards() {
        let front = feet_forward(&standing(0.0, 0.0));
        let tilt = 1.0 / 1.04f64.sqrt();
        for f in front {
            assert!((f - tilt).abs() < 1e-9, "{f}");
        }
        assert!(!faces_backwards(&standing(0.0, 0.0), 0.4));
        // Turned half round: both feet at −0.98.
        assert!(faces_backwards(&standing(180.0, 180.0), 0.4));
        // Turned out to 107° and 115° (−0.28, −0.41): not backwards.
        let spread = standing(107.0, 115.0);
        let [l, r] = feet_forward(&spread);
        assert!(
            (l + 0.28).abs() < 0.01 && (r + 0.41).abs() < 0.01,
            "{l} {r}"
        );
        assert!(!faces_backwards(&spread, 0.4));
        // One foot kicked backwards, the other forwards.
        assert!(!faces_backwards(&standing(0.0, 170.0), 0.4));
        // With no margin both feet just past square would count.
        assert!(faces_backwards(&spread, 0.0));
    }

    #[test]
    fn the_neck_towards_a_head_puts_its_centre_there() {
        // Breast at the origin, neck 80 mm, head centre 60 mm beyond: a
        // head 100 mm straight up is reached with the neck at cos 0.8 from
        // the vertical (a 3-4-5 triangle), on the side the neck leans to.
        let lean = DVec3::new(1.0, 0.0, 1.0).normalize();
        let head = DVec3::new(0.0, 0.0, 100.0);
        let n = neck_towards(DVec3::ZERO, lean, head, 80.0, 60.0);
        assert!((n - DVec3::new(0.6, 0.0, 0.8)).length() < 1e-9, "{n}");
        assert!(((head - n * 80.0).length() - 60.0).abs() < 1e-9);
        // A head out of reach: the neck points straight at it.
        let far = DVec3::new(0.0, 300.0, 400.0);
        let n = neck_towards(DVec3::ZERO, lean, far, 80.0, 60.0);
        assert!((n - DVec3::new(0.0, 0.6, 0.8)).length() < 1e-9, "{n}");
    }

    /// Hand-computed cases: crossing, parallel, end to end, and a point.
    #[test]
    fn segment_distances_match_hand_computed_cases() {
        let v = DVec3::new;
        let cases = [
            // Perpendicular, crossing over each other 5 mm apart.
            (
                (v(-1.0, 0.0, 0.0), v(1.0, 0.0, 0.0)),
                (v(0.0, -1.0, 5.0), v(0.0, 1.0, 5.0)),
                5.0,
            ),
            // Parallel and overlapping along their length, 3 mm apart.
            (
                (v(0.0, 0.0, 0.0), v(10.0, 0.0, 0.0)),
                (v(4.0, 3.0, 0.0), v(20.0, 3.0, 0.0)),
                3.0,
            ),
            // Collinear, a 2 mm gap between their ends.
            (
                (v(0.0, 0.0, 0.0), v(10.0, 0.0, 0.0)),
                (v(12.0, 0.0, 0.0), v(20.0, 0.0, 0.0)),
                2.0,
            ),
            // The lines cross at (20, 0, 0), beyond the first segment's
            // end (10, 0, 0): 10 mm.
            (
                (v(0.0, 0.0, 0.0), v(10.0, 0.0, 0.0)),
                (v(20.0, -5.0, 0.0), v(20.0, 5.0, 0.0)),
                10.0,
            ),
            // Skew: ends (10, 0, 0) and (13, 4, 0) are nearest (3-4-5).
            (
                (v(0.0, 0.0, 0.0), v(10.0, 0.0, 0.0)),
                (v(13.0, 4.0, 0.0), v(13.0, 9.0, 0.0)),
                5.0,
            ),
            // A zero-length segment (a point) over the middle of the other.
            (
                (v(0.0, 0.0, 0.0), v(10.0, 0.0, 0.0)),
                (v(5.0, 0.0, 7.0), v(5.0, 0.0, 7.0)),
                7.0,
            ),
        ];
        for (a, b, want) in cases {
            for (p, q) in [(a, b), (b, a), ((a.1, a.0), b), (a, (b.1, b.0))] {
                let got = segment_distance(p, q);
                assert!((got - want).abs() < 1e-9, "{p:?} {q:?}: {got} for {want}");
            }
        }
    }

    /// The climbs score no point twice, and reach what a climb that
    /// rescores its old points reaches (none of them could win again).
    #[test]
    fn a_climb_scores_each_point_once() {
        use std::cell::RefCell;
        let (mut scored, mut rescoring) = (0, 0);
        for (ca, cb) in [(0.3, -0.2), (-0.71, 0.05), (0.0, 0.0), (1.9, 1.3)] {
            let g = |a: f64, b: f64| -((a - ca) * (a - ca) + 3.0 * (b - cb) * (b - cb));
            let tried = RefCell::new(Vec::new());
            let (a, b) = climb_2d(
                |a, b| {
                    tried.borrow_mut().push((a, b));
                    g(a, b)
                },
                0.4,
                0.01,
            );
            let tried = tried.into_inner();
            for (i, p) in tried.iter().enumerate() {
                for q in &tried[..i] {
                    assert!(
                        (p.0 - q.0).abs() > 1e-9 || (p.1 - q.1).abs() > 1e-9,
                        "{p:?} scored twice"
                    );
                }
            }
            // The same climb rescoring its old points, for comparison.
            let mut best = (0.0f64, 0.0f64, g(0.0, 0.0));
            let (mut step, mut calls) = (0.4, 1);
            while step >= 0.01 {
                let mut moved = false;
                for (i, k) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
                    let (x, y) = (best.0 + i * step, best.1 + k * step);
                    calls += 1;
                    if g(x, y) > best.2 {
                        best = (x, y, g(x, y));
                        moved = true;
                    }
                }
                if !moved {
                    step /= 2.0;
                }
            }
            assert_eq!((a, b), (best.0, best.1), "optimum at ({ca}, {cb})");
            assert!(tried.len() <= calls, "{} points vs {calls}", tried.len());
            (scored, rescoring) = (scored + tried.len(), rescoring + calls);
            let x = search_1d(|x| -(x - ca) * (x - ca), 0.1, 0.001);
            assert!((x - ca).abs() < 0.002, "1-d optimum {x} for {ca}");
        }
        assert!(scored < rescoring, "{scored} points vs {rescoring}");
    }

    #[test]
    fn a_thigh_on_the_other_one_pays_the_weight() {
        // Hips 200 mm apart, the right thigh hanging 400 mm.
        let (lh, rh) = (
            DVec3::new(0.0, 100.0, 900.0),
            DVec3::new(0.0, -100.0, 900.0),
        );
        let right = (rh, rh - DVec3::Z * 400.0);
        let hanging = -DVec3::Z * 400.0;
        assert_eq!(on_other_thigh((lh, hanging), right, 50.0, 0.3), 0.0);
        // Aimed at the right knee: 0 mm from its axis there.
        let onto = right.1 - lh;
        assert_eq!(on_other_thigh((lh, onto), right, 50.0, 0.3), 0.3);
        // Swung 30° inwards (towards -y): its knee 400 sin 30° = 200 mm
        // across and 400 cos 30° = 346 mm down, on the right thigh's axis.
        let a = 30f64.to_radians();
        let inwards = DVec3::new(0.0, -a.sin(), -a.cos()) * 400.0;
        assert_eq!(on_other_thigh((lh, inwards), right, 50.0, 0.3), 0.3);
        // Swung 10° inwards: its knee 200 - 400 sin 10° = 130.5 mm from
        // the right thigh's axis.
        let a = 10f64.to_radians();
        let slightly = DVec3::new(0.0, -a.sin(), -a.cos()) * 400.0;
        assert_eq!(on_other_thigh((lh, slightly), right, 130.0, 0.3), 0.0);
        assert_eq!(on_other_thigh((lh, slightly), right, 131.0, 0.3), 0.3);
    }

    #[test]
    fn the_torsos_all_round_search_keeps_above_the_horizontal() {
        let n = 64;
        let torso: Vec<DVec3> = all_round(Cylinder::Torso, n).collect();
        assert!(torso.iter().all(|d| d.z >= 0.0));
        // About the upper half of the sphere's directions.
        assert!((30..=34).contains(&torso.len()), "{}", torso.len());
        assert!(torso.iter().any(|d| d.z > 0.95));
        for c in [Cylinder::LThigh, Cylinder::RForearm, Cylinder::Neck] {
            let all: Vec<DVec3> = all_round(c, n).collect();
            assert_eq!(all.len(), n);
            assert!(all.iter().any(|d| d.z < -0.95), "{c:?}");
        }
    }

    #[test]
    fn the_selected_median_is_the_sorted_middle() {
        let mut rng = voxcap_core::rng::Rng::new(7);
        let mut scratch = Vec::new();
        for n in [1usize, 2, 3, 6, 149, 150] {
            // Ties and negatives too: scores are counts less penalties.
            let v: Vec<f64> = (0..n)
                .map(|_| (rng.range(-50.0, 200.0) / 10.0).round())
                .collect();
            let mut sorted = v.clone();
            sorted.sort_by(f64::total_cmp);
            let ring: std::collections::VecDeque<f64> = v.iter().copied().collect();
            assert_eq!(median_in(&ring, &mut scratch), sorted[n / 2], "{v:?}");
            assert_eq!(median_in(&v, &mut scratch), sorted[n / 2]);
        }
        assert_eq!(median_in(&Vec::<f64>::new(), &mut scratch), 0.0);
        // Hand-computed: the upper middle of an even count.
        assert_eq!(median_in(&[4.0, 1.0, 3.0, 2.0], &mut scratch), 3.0);
    }

    #[test]
    fn a_joint_bent_past_its_limit_pays_the_weight_per_unit_of_cosine() {
        let thigh = DVec3::new(0.0, 0.0, -1.0);
        let at = |deg: f64| {
            let a = deg.to_radians();
            // A shank bent `deg` from the thigh's direction, backwards.
            DVec3::new(-a.sin(), 0.0, -a.cos())
        };
        // Within the knee's 155°: free, whatever the weight.
        assert_eq!(flex_limit(thigh, at(0.0), 155.0, 40.0), 0.0);
        assert_eq!(flex_limit(thigh, at(154.0), 155.0, 40.0), 0.0);
        // Folded flat onto the thigh: 1 − cos 25° of cosine past the limit.
        let folded = flex_limit(thigh, at(180.0), 155.0, 40.0);
        let beyond = 155f64.to_radians().cos() + 1.0;
        assert!((folded - 40.0 * beyond).abs() < 1e-9, "{folded}");
        // 1° past the limit costs 29 % of the fit at 40, 3.6 % at 5.
        let one = flex_limit(thigh, at(156.0), 155.0, 40.0);
        assert!((one - 0.2895).abs() < 0.01, "{one}");
        let soft = flex_limit(thigh, at(156.0), 155.0, 5.0);
        assert!((soft * 8.0 - one).abs() < 1e-9);
    }

    #[test]
    fn a_checked_turn_is_the_candidate_the_arms_fill_best() {
        let phi = 20f64.to_radians();
        // Arms filling best where the girdle did not turn.
        assert_eq!(checked_turn(phi, |c| -c.abs()), 0.0);
        // Best at half the turn.
        let half = checked_turn(phi, |c| -(c - 0.5 * phi).abs());
        assert!((half - 0.5 * phi).abs() < 1e-12);
        // Best at the measured turn, for either sign.
        assert_eq!(checked_turn(-phi, |c| c.abs()), -phi);
        // Evidence that cannot tell them apart keeps the measurement.
        assert_eq!(checked_turn(phi, |_| 7.0), phi);
        // The three candidates are scored once each.
        let mut seen = Vec::new();
        checked_turn(phi, |c| {
            seen.push(c);
            0.0
        });
        assert_eq!(seen, vec![phi, 0.5 * phi, 0.0]);
    }
}
