//! voxcap's configuration file (TOML). The raw structs below are what the
//! file holds — their doc comments are the user documentation, rendered in
//! `docs/config.md` — and [`Config::load`] validates them into typed values.
//! Unknown keys are errors; every error names the file, the key path and the
//! bad value.
//!
//! Paths inside a config are relative to the directory of the config file.

use crate::diag::{ConfigError, exact, from_toml};
use crate::geometry::import::{CalibrationFormat, ImportOptions, import};
use crate::rig::{Rig, RigFile};
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// The whole file.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    /// Where the cameras are and how they are calibrated.
    pub rig: RawRig,
    /// The capture volume that is carved into voxels.
    #[serde(default)]
    pub volume: RawVolume,
    /// The trigger controller.
    #[serde(default)]
    pub trigger: TriggerConfig,
    /// Camera backends and per-camera acquisition settings.
    #[serde(default)]
    pub acquisition: AcquisitionConfig,
    /// Frame-sync barrier policy.
    #[serde(default)]
    pub sync: SyncConfig,
    /// Background model and segmentation.
    #[serde(default)]
    pub silhouette: SilhouetteConfig,
    /// Visual-hull carving.
    #[serde(default)]
    pub carve: CarveConfig,
    /// Skeleton tracking.
    #[serde(default)]
    pub track: TrackConfig,
    /// Where poses go.
    #[serde(default)]
    pub outputs: OutputsConfig,
    /// The web viewer and the metrics/health endpoints.
    #[serde(default)]
    pub http: HttpConfig,
    /// Session recording.
    #[serde(default)]
    pub recording: RecordingConfig,
    /// Simulated devices (`simcams room`, the embedded demo). A real room has none.
    #[serde(default)]
    pub simulate: Option<SimulateConfig>,
}

/// `[rig]`: give `file` (a voxcap rig file) or `calibration` (another tool's file).
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawRig {
    /// A voxcap rig file (see `config/rigs/`).
    #[serde(default)]
    pub file: Option<PathBuf>,
    /// Inline rig, same keys as a rig file (`rate_hz`, `[[rig.inline.camera]]`).
    #[serde(default)]
    pub inline: Option<RigFile>,
    /// A calibration written by another tool.
    #[serde(default)]
    pub calibration: Option<CalibrationRef>,
    /// Camera frame rate in Hz; overrides the rig file's, required with `calibration`.
    #[serde(default)]
    pub rate_hz: Option<f64>,
}

/// `rig.calibration`: a calibration file of another tool.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationRef {
    /// One of `easymocap`, `anipose`, `caliscope`, `voxelpose`.
    pub format: CalibrationFormat,
    /// The file (for `easymocap`, the directory holding intri.yml and extri.yml).
    pub file: PathBuf,
    /// Length of the file's unit in mm (1000 for metres). Default: the format's convention.
    #[serde(default)]
    pub unit_mm: Option<f64>,
    /// `[width, height]` for formats that do not store the image size.
    #[serde(default, deserialize_with = "exact::array_opt")]
    pub image_size: Option<[u32; 2]>,
}

/// `[volume]`: an axis-aligned box in the world frame, carved at `voxel_mm`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawVolume {
    /// Minimum corner `[x, y, z]`, mm.
    #[serde(default = "default_min", deserialize_with = "exact::array")]
    pub min_mm: [f64; 3],
    /// Maximum corner `[x, y, z]`, mm.
    #[serde(default = "default_max", deserialize_with = "exact::array")]
    pub max_mm: [f64; 3],
    /// Voxel edge length, mm (the paper uses 5).
    #[serde(default = "default_voxel")]
    pub voxel_mm: f64,
}

fn default_min() -> [f64; 3] {
    [-1000.0, -1000.0, 0.0]
}
fn default_max() -> [f64; 3] {
    [1000.0, 1000.0, 2200.0]
}
fn default_voxel() -> f64 {
    5.0
}

impl Default for RawVolume {
    fn default() -> Self {
        Self {
            min_mm: default_min(),
            max_mm: default_max(),
            voxel_mm: default_voxel(),
        }
    }
}

/// The validated capture volume.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Volume {
    pub min_mm: DVec3,
    pub max_mm: DVec3,
    pub voxel_mm: f64,
}

impl Volume {
    /// Voxels along each axis.
    pub fn dims(&self) -> [usize; 3] {
        let e = (self.max_mm - self.min_mm) / self.voxel_mm;
        [
            e.x.round() as usize,
            e.y.round() as usize,
            e.z.round() as usize,
        ]
    }

    pub fn centre_mm(&self) -> DVec3 {
        (self.min_mm + self.max_mm) * 0.5
    }

    pub fn validate(raw: &RawVolume, file: &Path) -> Result<Volume, ConfigError> {
        let min = DVec3::from_array(raw.min_mm);
        let max = DVec3::from_array(raw.max_mm);
        if !min.is_finite() || !max.is_finite() {
            return Err(ConfigError::new(file, "volume", "corners must be finite"));
        }
        for (axis, (a, b)) in ["x", "y", "z"]
            .iter()
            .zip(min.to_array().iter().zip(max.to_array()))
        {
            if *a >= b {
                return Err(ConfigError::new(
                    file,
                    "volume.max_mm",
                    format!("{axis}: max {b} mm must be greater than min {a} mm"),
                ));
            }
        }
        let v = raw.voxel_mm;
        if !(v.is_finite() && (0.5..=500.0).contains(&v)) {
            return Err(ConfigError::new(
                file,
                "volume.voxel_mm",
                format!("= {v}: expected a voxel size between 0.5 and 500 mm"),
            ));
        }
        let vol = Volume {
            min_mm: min,
            max_mm: max,
            voxel_mm: v,
        };
        let d = vol.dims();
        if d.iter().any(|n| *n > 4096) {
            return Err(ConfigError::new(
                file,
                "volume.voxel_mm",
                format!(
                    "= {v}: the volume would be {}×{}×{} voxels (at most 4096 per axis)",
                    d[0], d[1], d[2]
                ),
            ));
        }
        Ok(vol)
    }
}

/// `[trigger]`: what fires the cameras.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TriggerConfig {
    /// `triggerbox` (Braid triggerbox on a serial port), `software` (voxcap
    /// fires a software trigger into each camera) or `free-run` (cameras run
    /// on their own clocks; frames are grouped by timestamp).
    #[serde(default)]
    pub mode: TriggerMode,
    /// Serial device of the triggerbox, e.g. `/dev/ttyUSB0` (mode `triggerbox`).
    /// Unset with `[simulate] triggerbox = true`: `voxcap run` starts the
    /// simulated triggerbox itself, on a pty of its own.
    #[serde(default)]
    pub device: Option<PathBuf>,
    /// Pulse rate, Hz. Default: the rig's rate.
    #[serde(default)]
    pub rate_hz: Option<f64>,
    /// Pause between `S0` (stop) and `S1` (start) so every camera drains, ms.
    #[serde(default = "default_start_gap")]
    pub start_gap_ms: u64,
    /// Interval between clock queries, ms.
    #[serde(default = "default_clock_query")]
    pub clock_query_ms: u64,
    /// Clock samples whose round trip exceeds this are discarded, ms.
    #[serde(default = "default_max_rtt")]
    pub max_round_trip_ms: f64,
    /// How long to wait after opening the port before the first `V?` (a Nano resets on open), ms.
    #[serde(default = "default_open_wait")]
    pub open_wait_ms: u64,
    /// The longest wait before the first pulse for every camera to open and
    /// arm (a pulse before then is one that camera misses); the pulses then
    /// start without the cameras still missing, named in a warning, ms.
    #[serde(default = "default_arm_wait")]
    pub arm_wait_ms: u64,
}

fn default_start_gap() -> u64 {
    1000
}
fn default_clock_query() -> u64 {
    100
}
fn default_max_rtt() -> f64 {
    10.0
}
fn default_open_wait() -> u64 {
    500
}
fn default_arm_wait() -> u64 {
    10_000
}

impl Default for TriggerConfig {
    fn default() -> Self {
        Self {
            mode: TriggerMode::default(),
            device: None,
            rate_hz: None,
            start_gap_ms: default_start_gap(),
            clock_query_ms: default_clock_query(),
            max_round_trip_ms: default_max_rtt(),
            open_wait_ms: default_open_wait(),
            arm_wait_ms: default_arm_wait(),
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TriggerMode {
    Triggerbox,
    #[default]
    Software,
    FreeRun,
}

/// Camera backends.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// Virtual cameras rendering the simulated room live.
    #[default]
    Sim,
    /// GigE Vision through Aravis (build with `--features gige`).
    Gige,
    /// Video4Linux2 (build with `--features v4l2`).
    V4l2,
    /// Virtual cameras playing back a recorded session (`acquisition.replay`),
    /// one frame per trigger pulse, in the session's order (looping).
    Replay,
}

/// `[acquisition]`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct AcquisitionConfig {
    /// Backend of every camera without its own `backend`.
    #[serde(default)]
    pub backend: Backend,
    /// Frame buffers pooled per camera (bounded: a camera with none free drops its frame).
    #[serde(default = "default_pool")]
    pub buffers_per_camera: usize,
    /// Per-camera settings, matched to rig cameras by `id`.
    #[serde(default, rename = "camera")]
    pub cameras: Vec<CameraAcquisition>,
    /// Backend `replay`: the session directory the virtual cameras play back.
    #[serde(default)]
    pub replay: Option<PathBuf>,
}

fn default_pool() -> usize {
    8
}

impl Default for AcquisitionConfig {
    fn default() -> Self {
        Self {
            backend: Backend::default(),
            replay: None,
            buffers_per_camera: default_pool(),
            cameras: Vec::new(),
        }
    }
}

/// `[[acquisition.camera]]`: settings of one camera.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CameraAcquisition {
    /// The rig camera these settings belong to.
    pub id: String,
    /// Overrides `acquisition.backend`.
    #[serde(default)]
    pub backend: Option<Backend>,
    /// GigE: the Aravis device id (`Aravis-Fake-GV01`) or the camera's serial number.
    #[serde(default)]
    pub device_id: Option<String>,
    /// GigE: `Line0`..`Line3` for a hardware trigger wire, `Software` for software triggers.
    #[serde(default)]
    pub trigger_source: Option<String>,
    /// Exposure time, µs.
    #[serde(default)]
    pub exposure_us: Option<f64>,
    /// Analog gain (GenICam `Gain`, or `GainRaw` when only that exists).
    #[serde(default)]
    pub gain: Option<f64>,
    /// GigE stream packet size, bytes (1400 is safe; jumbo frames need a NIC set up for them).
    #[serde(default)]
    pub packet_size: Option<u32>,
    /// V4L2: device path, e.g. `/dev/video0`.
    #[serde(default)]
    pub device: Option<PathBuf>,
    /// Known delay from exposure to the host timestamp, µs (subtracted before pulse matching).
    #[serde(default)]
    pub latency_us: Option<f64>,
}

/// `[sync]`: the frame-sync barrier.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SyncConfig {
    /// A frameset goes out incomplete this long after its pulse if a camera has not delivered, ms.
    #[serde(default = "default_deadline")]
    pub deadline_ms: f64,
    /// Free-run: frames within this of a group's first frame join it, ms. Default: half a period.
    #[serde(default)]
    pub group_window_ms: Option<f64>,
    /// Framesets waiting for compute; when full the oldest is dropped (and counted).
    #[serde(default = "default_queue")]
    pub queue_depth: usize,
}

fn default_deadline() -> f64 {
    25.0
}
fn default_queue() -> usize {
    4
}

impl Default for SyncConfig {
    fn default() -> Self {
        Self {
            deadline_ms: default_deadline(),
            group_window_ms: None,
            queue_depth: default_queue(),
        }
    }
}

/// `[silhouette]`: background model and segmentation.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SilhouetteConfig {
    /// Empty-room framesets used to learn the background (live: `voxcap background`).
    #[serde(default = "default_bg_frames")]
    pub background_frames: usize,
    /// Foreground where |pixel − background| > max(min_threshold, k_sigma × spread).
    #[serde(default = "default_k_sigma")]
    pub k_sigma: f32,
    /// Lower bound of the threshold, grey levels.
    #[serde(default = "default_min_threshold")]
    pub min_threshold: u8,
    /// Foreground blobs smaller than this are removed, pixels.
    #[serde(default = "default_min_blob")]
    pub min_blob_px: u32,
    /// Background holes smaller than this are filled, pixels.
    #[serde(default = "default_max_hole")]
    pub max_hole_px: u32,
    /// Suppress cast shadows (pixels darker than the background by a uniform factor).
    #[serde(default)]
    pub shadow_suppression: bool,
    /// Hysteresis, a fraction of the threshold from 0 (off) to 1: a pixel
    /// differing from the background by more than this fraction of its
    /// threshold is foreground too where it joins foreground (8-connected,
    /// through such pixels). It keeps a body's low-contrast parts whole
    /// (the shaded underside of a head against a dark floor), whose holes
    /// would carve tunnels through the hull. Not applied with
    /// `shadow_suppression`.
    #[serde(default = "default_hysteresis")]
    pub hysteresis: f32,
}

fn default_bg_frames() -> usize {
    10
}
fn default_k_sigma() -> f32 {
    4.0
}
fn default_min_threshold() -> u8 {
    12
}
fn default_min_blob() -> u32 {
    40
}
fn default_max_hole() -> u32 {
    30
}
fn default_hysteresis() -> f32 {
    0.8
}

impl Default for SilhouetteConfig {
    fn default() -> Self {
        Self {
            background_frames: default_bg_frames(),
            k_sigma: default_k_sigma(),
            min_threshold: default_min_threshold(),
            min_blob_px: default_min_blob(),
            max_hole_px: default_max_hole(),
            shadow_suppression: false,
            hysteresis: default_hysteresis(),
        }
    }
}

/// `[carve]`: the visual hull.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CarveConfig {
    /// Keep a voxel that falls outside at most this many silhouettes (survives a bad mask).
    #[serde(default)]
    pub tolerate_misses: u32,
    /// `footprint` (a camera keeps a voxel when its projected cube touches
    /// the silhouette: the hull contains the body) or `centre` (the voxel's
    /// centre must fall in the silhouette: the classic, thinner hull).
    #[serde(default)]
    pub rule: CarveRuleConfig,
    /// Footprint rule: pixels of slack around the projected cube (a pixel is
    /// foreground when the body covers its centre, so the silhouette's rim
    /// needs about half a pixel for the hull to contain the body).
    #[serde(default = "default_margin")]
    pub margin_px: f32,
    /// Edge of the coarsest cells, in voxels (a power of two: 32 → 160 mm at 5 mm).
    #[serde(default = "default_top_cell")]
    pub top_cell_voxels: u32,
    /// A frameset with frames from fewer cameras is not carved (counted as
    /// skipped): from few views the hull is mostly phantom volume, slow to
    /// track and no use to it. Default: three quarters of the rig, rounded up.
    #[serde(default)]
    pub min_cameras: Option<u32>,
}

impl CarveConfig {
    /// The fewest cameras a frameset needs to be carved, for a rig of `cameras`.
    pub fn min_cameras_of(&self, cameras: usize) -> usize {
        let default = (cameras * 3).div_ceil(4);
        (self.min_cameras.map_or(default, |m| m as usize)).clamp(1, cameras.max(1))
    }
}

fn default_margin() -> f32 {
    0.5
}

fn default_top_cell() -> u32 {
    32
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum CarveRuleConfig {
    #[default]
    Footprint,
    Centre,
}

impl Default for CarveConfig {
    fn default() -> Self {
        Self {
            tolerate_misses: 0,
            min_cameras: None,
            rule: CarveRuleConfig::default(),
            margin_px: default_margin(),
            top_cell_voxels: default_top_cell(),
        }
    }
}

/// `[track]`: the body model fit.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TrackConfig {
    /// `gm11` (the paper's grey model) or `constant-velocity`.
    #[serde(default)]
    pub predictor: Predictor,
    /// Samples in each parameter's sliding prediction window.
    #[serde(default = "default_window")]
    pub window: usize,
    /// A body profile (limb lengths and radii) to load instead of measuring it from the T-pose.
    #[serde(default)]
    pub profile: Option<PathBuf>,
    /// Seconds of an empty room (the person walked out) that end a track;
    /// the next T-pose starts a new one, its profile measured again unless
    /// `profile` is given. 0 keeps the track forever.
    #[serde(default = "default_release_after")]
    pub release_after_empty_s: f64,
}

fn default_release_after() -> f64 {
    1.0
}

fn default_window() -> usize {
    5
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self {
            predictor: Predictor::default(),
            window: default_window(),
            profile: None,
            release_after_empty_s: default_release_after(),
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Predictor {
    #[default]
    Gm11,
    ConstantVelocity,
}

/// `[outputs]`: live streams and files.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OutputsConfig {
    /// A second listener for the WebSocket pose stream alone (the stream is
    /// always at `ws://<http.listen>/ws`; schema in `docs/protocols.md`).
    #[serde(default)]
    pub websocket: Option<WebsocketOutput>,
    /// VMC receivers (OSC over UDP, one bundle per pose; see `docs/protocols.md`).
    #[serde(default)]
    pub osc: Vec<OscOutput>,
    /// Files written while running.
    #[serde(default)]
    pub files: Vec<FileOutput>,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct WebsocketOutput {
    /// Listen address (127.0.0.1 unless you mean to expose it).
    pub listen: SocketAddr,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OscOutput {
    /// UDP target, e.g. `127.0.0.1:39539` (VMC's default port).
    pub target: SocketAddr,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FileOutput {
    /// `jsonl`, `bvh`, `c3d` or `trc`.
    pub format: FileFormat,
    /// Output path.
    pub path: PathBuf,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum FileFormat {
    Jsonl,
    Bvh,
    C3d,
    Trc,
}

/// `[http]`: the viewer page at `/`, the pose stream at `/ws`, `/hello`, `/stats`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct HttpConfig {
    /// Listen address; `none` disables HTTP.
    #[serde(default = "default_http")]
    pub listen: Option<SocketAddr>,
}

fn default_http() -> Option<SocketAddr> {
    Some(SocketAddr::from(([127, 0, 0, 1], 8080)))
}

impl Default for HttpConfig {
    fn default() -> Self {
        Self {
            listen: default_http(),
        }
    }
}

/// `[recording]`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingConfig {
    /// Directory where `voxcap run` writes sessions (when enabled) and `voxcap record` defaults to.
    #[serde(default)]
    pub dir: Option<PathBuf>,
    /// Record every frameset while running.
    #[serde(default)]
    pub enabled: bool,
    /// Frame codec: `raw` (fastest, largest) or `png` (lossless, about half the size).
    #[serde(default)]
    pub codec: crate::session::Codec,
    /// Framesets queued for the writer thread; beyond that they are dropped and counted.
    #[serde(default = "default_rec_queue")]
    pub queue_depth: usize,
}

fn default_rec_queue() -> usize {
    64
}

impl Default for RecordingConfig {
    fn default() -> Self {
        Self {
            dir: None,
            enabled: false,
            codec: crate::session::Codec::default(),
            queue_depth: default_rec_queue(),
        }
    }
}

/// `[simulate]`: the simulated parts of a room.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SimulateConfig {
    /// Motion the virtual cameras render: a BVH path or `builtin:walk|arms|tpose`.
    #[serde(default)]
    pub motion: Option<String>,
    /// Noise and texture seed.
    #[serde(default)]
    pub seed: u64,
    /// A simulated triggerbox: on `trigger.device` when set (started by
    /// `simcams room`), else started by `voxcap run` in-process.
    #[serde(default)]
    pub triggerbox: bool,
    /// Fake GigE Vision cameras to start (Aravis's fake camera, in `simcams room`).
    #[serde(default)]
    pub fake_gige: Vec<FakeGige>,
    /// UDP address where voxcap's virtual cameras listen for the trigger
    /// wire (the simulated triggerbox sends each pulse there).
    #[serde(default = "default_wire")]
    pub wire: std::net::SocketAddr,
    /// Pulses that show the empty room before the person walks in (the
    /// background model learns from them).
    #[serde(default = "default_bg_pulses")]
    pub background_pulses: u64,
    /// At most this many seconds of the person (T-pose, blend, motion)
    /// before it loops. Later passes start at the motion (the T-pose opens
    /// the run only) unless `tpose_each_pass`. The loop ends, within the
    /// second half of the motion, where the motion comes nearest to its
    /// first frame in pose and speed (a walk on a circle loops after whole
    /// laps), and its last second blends into the pass's first pose: no
    /// jump at the loop.
    #[serde(default = "default_loop_s")]
    pub loop_s: f64,
    /// Every pass opens with the T-pose (held 1 s, then blended into the
    /// motion), as an actor starting each take: a tracker that missed the
    /// first one (a slow host still learning the background) starts at the
    /// next, and a lost one is restarted there.
    #[serde(default)]
    pub tpose_each_pass: bool,
}

fn default_wire() -> std::net::SocketAddr {
    std::net::SocketAddr::from(([127, 0, 0, 1], 39570))
}
fn default_bg_pulses() -> u64 {
    15
}
fn default_loop_s() -> f64 {
    20.0
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FakeGige {
    /// Serial number; the camera appears as `Aravis-Fake-<serial>`.
    pub serial: String,
    /// Loopback address of its own, e.g. `127.0.0.2`.
    pub address: std::net::Ipv4Addr,
}

/// A validated configuration.
#[derive(Clone, Debug)]
pub struct Config {
    /// The file it came from (`<embedded>` for the built-in default).
    pub source: PathBuf,
    pub rig: Rig,
    pub volume: Volume,
    pub raw: RawConfig,
}

/// The embedded default: the simulated capture room on the paper's 16-camera rig.
pub const EMBEDDED_CONFIG: &str = include_str!("../../config/voxcap.toml");
/// The paper's rig, embedded so the default config needs no files.
pub const EMBEDDED_PAPER16: &str = include_str!("../../config/rigs/paper16.toml");

impl Config {
    /// Reads and validates a config file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::new(path, "", format!("cannot read config: {e}")))?;
        Self::from_text(path, &text, path.parent().unwrap_or(Path::new(".")))
    }

    /// The embedded default config (the simulated room, paper16 rig).
    pub fn embedded() -> Config {
        let path = Path::new("<embedded>/voxcap.toml");
        Self::from_text(path, EMBEDDED_CONFIG, Path::new("<embedded>"))
            .expect("the embedded config is valid (checked by a unit test)")
    }

    /// Parses config text; relative paths resolve against `base`.
    pub fn from_text(path: &Path, text: &str, base: &Path) -> Result<Config, ConfigError> {
        let raw: RawConfig = from_toml(path, text)?;
        Self::validate(path, raw, base)
    }

    fn validate(path: &Path, mut raw: RawConfig, base: &Path) -> Result<Config, ConfigError> {
        let resolve = |p: &Path| {
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                base.join(p)
            }
        };
        let sources = [
            raw.rig.file.is_some(),
            raw.rig.inline.is_some(),
            raw.rig.calibration.is_some(),
        ];
        if sources.iter().filter(|s| **s).count() != 1 {
            return Err(ConfigError::new(
                path,
                "rig",
                "give exactly one of `file`, `inline` or `calibration`",
            ));
        }
        let mut rig = if let Some(file) = &raw.rig.file {
            let p = resolve(file);
            if base == Path::new("<embedded>") && file == Path::new("rigs/paper16.toml") {
                let rf: RigFile = from_toml(&p, EMBEDDED_PAPER16)?;
                rf.to_rig(&p, "")?
            } else {
                if !p.is_file() {
                    return Err(ConfigError::new(
                        path,
                        "rig.file",
                        format!("= \"{}\": no rig file at {}", file.display(), p.display()),
                    ));
                }
                Rig::load(&p)?
            }
        } else if let Some(inline) = &raw.rig.inline {
            inline.to_rig(path, "rig.inline")?
        } else {
            let c = raw.rig.calibration.as_ref().expect("checked above");
            let p = resolve(&c.file);
            let opts = ImportOptions {
                unit_mm: c.unit_mm,
                image_size: c.image_size.map(|[w, h]| (w, h)),
            };
            let cameras = import(c.format, &p, &opts)
                .map_err(|e| ConfigError::new(path, "rig.calibration", e.to_string()))?;
            let rate = raw.rig.rate_hz.ok_or_else(|| {
                ConfigError::new(
                    path,
                    "rig.rate_hz",
                    "required with `rig.calibration` (the file has no frame rate)",
                )
            })?;
            Rig {
                name: p
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                rate_hz: rate,
                cameras,
            }
        };
        if let Some(rate) = raw.rig.rate_hz {
            if !(rate.is_finite() && rate > 0.0 && rate <= 10_000.0) {
                return Err(ConfigError::new(
                    path,
                    "rig.rate_hz",
                    format!("= {rate}: expected a rate in Hz between 0 and 10000"),
                ));
            }
            rig.rate_hz = rate;
        }
        let volume = Volume::validate(&raw.volume, path)?;

        // Trigger
        let t = &raw.trigger;
        if let Some(r) = t.rate_hz
            && !(r.is_finite() && (0.1..=1000.0).contains(&r))
        {
            return Err(ConfigError::new(
                path,
                "trigger.rate_hz",
                format!("= {r}: expected 0.1 to 1000 Hz"),
            ));
        }
        let simulated_box = raw.simulate.as_ref().is_some_and(|s| s.triggerbox);
        if t.mode == TriggerMode::Triggerbox && t.device.is_none() && !simulated_box {
            return Err(ConfigError::new(
                path,
                "trigger.device",
                "mode = \"triggerbox\" needs the serial device path",
            ));
        }
        if !(t.max_round_trip_ms.is_finite() && t.max_round_trip_ms > 0.0) {
            return Err(ConfigError::new(
                path,
                "trigger.max_round_trip_ms",
                format!("= {}: must be positive", t.max_round_trip_ms),
            ));
        }
        if t.clock_query_ms == 0 {
            return Err(ConfigError::new(
                path,
                "trigger.clock_query_ms",
                "= 0: must be at least 1 ms",
            ));
        }
        if let Some(d) = &raw.trigger.device {
            raw.trigger.device = Some(resolve(d));
        }

        // Acquisition
        let acq = &raw.acquisition;
        if !(2..=1024).contains(&acq.buffers_per_camera) {
            return Err(ConfigError::new(
                path,
                "acquisition.buffers_per_camera",
                format!("= {}: expected 2 to 1024", acq.buffers_per_camera),
            ));
        }
        for (i, c) in acq.cameras.iter().enumerate() {
            let key = format!("acquisition.camera[{i}]");
            if rig.camera_index(&c.id).is_none() {
                let ids: Vec<&str> = rig.cameras.iter().map(|c| c.id.as_str()).collect();
                let mut msg = format!("id = \"{}\" is not a camera of the rig", c.id);
                if let Some(s) = crate::diag::did_you_mean(&c.id, ids.iter().copied()) {
                    msg.push_str(&format!(" (did you mean \"{s}\"?)"));
                }
                return Err(ConfigError::new(path, format!("{key}.id"), msg));
            }
            if acq.cameras[..i].iter().any(|o| o.id == c.id) {
                return Err(ConfigError::new(
                    path,
                    format!("{key}.id"),
                    format!("= \"{}\": listed twice", c.id),
                ));
            }
            if let Some(src) = &c.trigger_source {
                let ok = src == "Software"
                    || (src.starts_with("Line") && src[4..].parse::<u8>().is_ok());
                if !ok {
                    return Err(ConfigError::new(
                        path,
                        format!("{key}.trigger_source"),
                        format!("= \"{src}\": expected \"Software\" or \"Line0\"..\"Line7\""),
                    ));
                }
            }
            if let Some(e) = c.exposure_us
                && !(e.is_finite() && e > 0.0 && e < 1e7)
            {
                return Err(ConfigError::new(
                    path,
                    format!("{key}.exposure_us"),
                    format!("= {e}: expected a positive exposure in µs"),
                ));
            }
            if let Some(p) = c.packet_size
                && !(576..=16384).contains(&p)
            {
                return Err(ConfigError::new(
                    path,
                    format!("{key}.packet_size"),
                    format!("= {p}: expected 576 to 16384 bytes"),
                ));
            }
            let backend = c.backend.unwrap_or(acq.backend);
            if backend == Backend::Gige && c.device_id.is_none() {
                return Err(ConfigError::new(
                    path,
                    format!("{key}.device_id"),
                    "a GigE camera needs its Aravis device id or serial",
                ));
            }
            if backend == Backend::V4l2 && c.device.is_none() {
                return Err(ConfigError::new(
                    path,
                    format!("{key}.device"),
                    "a V4L2 camera needs its device path",
                ));
            }
        }
        if acq.backend == Backend::Replay && acq.replay.is_none() {
            return Err(ConfigError::new(
                path,
                "acquisition.replay",
                "backend \"replay\" needs the session directory to play back",
            ));
        }
        if !matches!(acq.backend, Backend::Sim | Backend::Replay) {
            for cam in &rig.cameras {
                if !acq.cameras.iter().any(|c| c.id == cam.id) {
                    return Err(ConfigError::new(
                        path,
                        "acquisition.camera",
                        format!(
                            "rig camera \"{}\" has no [[acquisition.camera]] entry (backend {:?} needs a device)",
                            cam.id, acq.backend
                        ),
                    ));
                }
            }
        }

        // Sync
        let s = &raw.sync;
        if !(s.deadline_ms.is_finite() && s.deadline_ms > 0.0 && s.deadline_ms < 10_000.0) {
            return Err(ConfigError::new(
                path,
                "sync.deadline_ms",
                format!("= {}: expected 0 to 10000 ms", s.deadline_ms),
            ));
        }
        if !(1..=1024).contains(&s.queue_depth) {
            return Err(ConfigError::new(
                path,
                "sync.queue_depth",
                format!("= {}: expected 1 to 1024", s.queue_depth),
            ));
        }
        // Silhouette / carve / track
        let sil = &raw.silhouette;
        if sil.background_frames == 0 || sil.background_frames > 1000 {
            return Err(ConfigError::new(
                path,
                "silhouette.background_frames",
                format!("= {}: expected 1 to 1000", sil.background_frames),
            ));
        }
        if !(sil.k_sigma.is_finite() && sil.k_sigma > 0.0) {
            return Err(ConfigError::new(
                path,
                "silhouette.k_sigma",
                format!("= {}: must be positive", sil.k_sigma),
            ));
        }
        if !(0.0..=1.0).contains(&sil.hysteresis) {
            return Err(ConfigError::new(
                path,
                "silhouette.hysteresis",
                format!("= {}: expected 0 (off) to 1", sil.hysteresis),
            ));
        }
        let c = &raw.carve;
        if !c.top_cell_voxels.is_power_of_two() || c.top_cell_voxels > 256 {
            return Err(ConfigError::new(
                path,
                "carve.top_cell_voxels",
                format!("= {}: expected a power of two up to 256", c.top_cell_voxels),
            ));
        }
        if c.tolerate_misses as usize >= rig.cameras.len() {
            return Err(ConfigError::new(
                path,
                "carve.tolerate_misses",
                format!(
                    "= {}: must be less than the number of cameras ({})",
                    c.tolerate_misses,
                    rig.cameras.len()
                ),
            ));
        }
        if let Some(m) = c.min_cameras
            && (m == 0 || m as usize > rig.cameras.len())
        {
            return Err(ConfigError::new(
                path,
                "carve.min_cameras",
                format!(
                    "= {m}: expected 1 to the number of cameras ({})",
                    rig.cameras.len()
                ),
            ));
        }
        if !(3..=64).contains(&raw.track.window) {
            return Err(ConfigError::new(
                path,
                "track.window",
                format!("= {}: expected 3 to 64 samples", raw.track.window),
            ));
        }
        let release = raw.track.release_after_empty_s;
        if !(release.is_finite() && (0.0..=3600.0).contains(&release)) {
            return Err(ConfigError::new(
                path,
                "track.release_after_empty_s",
                format!("= {release}: expected 0 to 3600 seconds"),
            ));
        }
        if let Some(p) = &raw.track.profile {
            raw.track.profile = Some(resolve(p));
        }
        for (i, f) in raw.outputs.files.iter_mut().enumerate() {
            if f.path.as_os_str().is_empty() {
                return Err(ConfigError::new(
                    path,
                    format!("outputs.files[{i}].path"),
                    "must not be empty",
                ));
            }
            f.path = resolve(&f.path);
        }
        if let Some(d) = &raw.recording.dir {
            raw.recording.dir = Some(resolve(d));
        }
        if let Some(d) = &raw.acquisition.replay {
            raw.acquisition.replay = Some(resolve(d));
        }
        if !(1..=100_000).contains(&raw.recording.queue_depth) {
            return Err(ConfigError::new(
                path,
                "recording.queue_depth",
                format!("= {}: expected 1 to 100000", raw.recording.queue_depth),
            ));
        }
        if let Some(sim) = &raw.simulate {
            for (i, f) in sim.fake_gige.iter().enumerate() {
                if f.serial.is_empty() || !f.serial.chars().all(|c| c.is_ascii_alphanumeric()) {
                    return Err(ConfigError::new(
                        path,
                        format!("simulate.fake_gige[{i}].serial"),
                        format!("= \"{}\": expected letters and digits", f.serial),
                    ));
                }
                if !f.address.is_loopback() {
                    return Err(ConfigError::new(
                        path,
                        format!("simulate.fake_gige[{i}].address"),
                        format!("= {}: fake cameras live on loopback (127.x.y.z)", f.address),
                    ));
                }
                if sim.fake_gige[..i].iter().any(|o| o.address == f.address) {
                    return Err(ConfigError::new(
                        path,
                        format!("simulate.fake_gige[{i}].address"),
                        format!(
                            "= {}: two fakes on one address misroute commands",
                            f.address
                        ),
                    ));
                }
            }
            if sim.triggerbox && raw.trigger.mode != TriggerMode::Triggerbox {
                return Err(ConfigError::new(
                    path,
                    "simulate.triggerbox",
                    "needs trigger.mode = \"triggerbox\" (the cameras would not follow it)",
                ));
            }
        }
        Ok(Config {
            source: path.to_path_buf(),
            rig,
            volume,
            raw,
        })
    }

    /// The pulse rate: the trigger's, else the rig's.
    pub fn rate_hz(&self) -> f64 {
        self.raw.trigger.rate_hz.unwrap_or(self.rig.rate_hz)
    }

    /// The acquisition settings of a rig camera (defaults when it has no entry).
    pub fn camera_acquisition(&self, id: &str) -> CameraAcquisition {
        self.raw
            .acquisition
            .cameras
            .iter()
            .find(|c| c.id == id)
            .cloned()
            .unwrap_or_else(|| CameraAcquisition {
                id: id.to_string(),
                ..Default::default()
            })
    }

    /// A human summary, as printed by `voxcap check`.
    pub fn summary(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let v = &self.volume;
        let d = v.dims();
        let _ = writeln!(s, "config   {}", self.source.display());
        let _ = writeln!(
            s,
            "rig      {}: {} cameras at {} Hz",
            self.rig.name,
            self.rig.cameras.len(),
            self.rate_hz()
        );
        for c in &self.rig.cameras {
            // Adding +0 prints -0.0 as 0.
            let p = c.centre_in_world() + glam::DVec3::ZERO;
            let acq = self.camera_acquisition(&c.id);
            let backend = acq.backend.unwrap_or(self.raw.acquisition.backend);
            let _ = writeln!(
                s,
                "  {:<10} {}x{}  f={:.1}px  at [{:.0}, {:.0}, {:.0}] mm  backend={:?}{}",
                c.id,
                c.width(),
                c.height(),
                c.intrinsics.fx,
                p.x,
                p.y,
                p.z,
                backend,
                acq.device_id.map(|d| format!(" ({d})")).unwrap_or_default()
            );
        }
        let _ = writeln!(
            s,
            "volume   [{:.0}, {:.0}, {:.0}] .. [{:.0}, {:.0}, {:.0}] mm at {} mm = {}×{}×{} voxels",
            v.min_mm.x,
            v.min_mm.y,
            v.min_mm.z,
            v.max_mm.x,
            v.max_mm.y,
            v.max_mm.z,
            v.voxel_mm,
            d[0],
            d[1],
            d[2]
        );
        let t = &self.raw.trigger;
        let _ = writeln!(
            s,
            "trigger  {:?}{}",
            t.mode,
            t.device
                .as_ref()
                .map(|d| format!(" on {}", d.display()))
                .unwrap_or_default()
        );
        let o = &self.raw.outputs;
        let _ = writeln!(
            s,
            "outputs  websocket={} osc={} files={}",
            o.websocket
                .as_ref()
                .map(|w| w.listen.to_string())
                .unwrap_or_else(|| "off".into()),
            o.osc.len(),
            o.files.len()
        );
        if let Some(l) = self.raw.http.listen {
            let _ = writeln!(s, "http     http://{l}/");
        }
        if let Some(sim) = &self.raw.simulate {
            let _ = writeln!(
                s,
                "simulate motion={} triggerbox={} fake_gige={}",
                sim.motion.as_deref().unwrap_or("builtin:walk"),
                sim.triggerbox,
                sim.fake_gige.len()
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_config_is_valid() {
        let c = Config::embedded();
        assert_eq!(c.rig.cameras.len(), 16);
        assert_eq!(c.volume.dims(), [400, 400, 440]);
    }

    fn load(text: &str) -> Result<Config, ConfigError> {
        let full = format!(
            "[rig]\ninline = {{ rate_hz = 30.0, camera = [{{ id = \"a\", size = [640, 480], fx = 500.0, fy = 500.0, cx = 320.0, cy = 240.0, camera_from_world = {{ rodrigues = [0.0, 0.0, 0.0], translation_mm = [0.0, 0.0, 3000.0] }} }}] }}\n{text}"
        );
        Config::from_text(Path::new("c.toml"), &full, Path::new("."))
    }

    #[test]
    fn volume_errors_name_key_and_value() {
        let e = load("[volume]\nvoxel_mm = -5\n").unwrap_err();
        assert_eq!(e.key, "volume.voxel_mm");
        assert!(e.message.contains("-5"), "{e}");
        let e = load("[volume]\nmin_mm = [0, 0, 0]\nmax_mm = [10, -1, 10]\n").unwrap_err();
        assert_eq!(e.key, "volume.max_mm");
    }

    #[test]
    fn unknown_section_key_suggests() {
        let e = load("[trigger]\nmod = \"software\"\n").unwrap_err();
        assert_eq!(e.key, "trigger.mod");
        assert!(e.message.contains("did you mean `mode`"), "{e}");
    }

    #[test]
    fn the_release_time_is_checked() {
        let e = load("[track]\nrelease_after_empty_s = -1.0\n").unwrap_err();
        assert_eq!(e.key, "track.release_after_empty_s");
        assert!(
            e.message.contains("= -1") && e.message.contains("0 to 3600"),
            "{e}"
        );
        assert!(load("[track]\nrelease_after_empty_s = nan\n").is_err());
        let c = load("[track]\nrelease_after_empty_s = 0\n").unwrap();
        assert_eq!(c.raw.track.release_after_empty_s, 0.0);
        assert_eq!(load("").unwrap().raw.track.release_after_empty_s, 1.0);
    }

    #[test]
    fn the_hysteresis_is_a_fraction_of_the_threshold() {
        for bad in ["-0.1", "1.5", "nan"] {
            let e = load(&format!("[silhouette]\nhysteresis = {bad}\n")).unwrap_err();
            assert_eq!(e.key, "silhouette.hysteresis");
            assert!(e.message.contains("expected 0 (off) to 1"), "{e}");
        }
        let c = load("[silhouette]\nhysteresis = 0.75\n").unwrap();
        assert_eq!(c.raw.silhouette.hysteresis, 0.75);
    }

    #[test]
    fn min_cameras_must_fit_the_rig() {
        let e = load("[carve]\nmin_cameras = 2\n").unwrap_err();
        assert_eq!(e.key, "carve.min_cameras");
        assert!(
            e.message.contains("= 2") && e.message.contains("(1)"),
            "{e}"
        );
        assert!(load("[carve]\nmin_cameras = 0\n").is_err());
        assert_eq!(
            load("[carve]\nmin_cameras = 1\n")
                .unwrap()
                .raw
                .carve
                .min_cameras,
            Some(1)
        );
        // Default: three quarters of the rig, rounded up.
        let c = CarveConfig::default();
        assert_eq!(
            (
                c.min_cameras_of(16),
                c.min_cameras_of(8),
                c.min_cameras_of(1)
            ),
            (12, 6, 1)
        );
    }

    #[test]
    fn acquisition_camera_must_exist() {
        let e = load("[[acquisition.camera]]\nid = \"b\"\n").unwrap_err();
        assert_eq!(e.key, "acquisition.camera[0].id");
    }
}
