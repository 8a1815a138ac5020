//! Property tests standing in for fuzzing on every CI run: valid inputs,
//! randomly damaged (bytes replaced, inserted, deleted, cut), fed to each
//! parser. A parser must return a value or an error naming the file —
//! never panic or hang. (Coverage-guided targets for the same parsers are in
//! `fuzz/`, see docs/testing.md.)

use proptest::prelude::*;
use std::path::Path;
use voxcap_core::config::Config;
use voxcap_core::geometry::opencv_yaml;

fn damage(text: &str, edits: &[(usize, u8, u8)], cut: usize) -> String {
    let mut b = text.as_bytes().to_vec();
    for (pos, op, val) in edits {
        if b.is_empty() {
            break;
        }
        let p = pos % b.len();
        match op % 3 {
            0 => b[p] = *val,
            1 => b.insert(p, *val),
            _ => {
                b.remove(p);
            }
        }
    }
    b.truncate(cut.min(b.len()));
    String::from_utf8_lossy(&b).into_owned()
}

fn edits() -> impl Strategy<Value = Vec<(usize, u8, u8)>> {
    proptest::collection::vec(
        (
            any::<usize>(),
            any::<u8>(),
            prop_oneof![
                any::<u8>(),
                Just(b'='),
                Just(b'['),
                Just(b'"'),
                Just(b'\n'),
                Just(b'-')
            ],
        ),
        0..6,
    )
}

const CONFIG: &str = include_str!("../../config/voxcap.toml");
const RIG: &str = include_str!("../../config/rigs/lab8.toml");
const INLINE_RIG: &str = "inline = { rate_hz = 30.0, camera = [{ id = \"cam00\", size = [640, 480], fx = 500.0, fy = 500.0, cx = 320.0, cy = 240.0, camera_from_world = { rodrigues = [0.0, 0.0, 0.0], translation_mm = [0.0, 0.0, 3000.0] } }] }";
const INTRI: &str = include_str!("../../tests/data/calib/easymocap/intri.yml");

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, .. ProptestConfig::default() })]

    #[test]
    fn config_parser_never_panics(e in edits(), cut in 0usize..4000) {
        let text = damage(CONFIG, &e, cut);
        // The rig file is inlined so the config stands alone.
        let text = text.replace("file = \"rigs/paper16.toml\"", INLINE_RIG);
        if let Err(err) = Config::from_text(Path::new("fuzz.toml"), &text, Path::new(".")) {
            prop_assert!(err.to_string().starts_with("fuzz.toml"), "{}", err);
        }
    }

    #[test]
    fn rig_parser_never_panics(e in edits(), cut in 0usize..12000) {
        let text = damage(RIG, &e, cut);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rig.toml");
        std::fs::write(&p, &text).unwrap();
        if let Err(err) = voxcap_core::rig::Rig::load(&p) {
            prop_assert!(err.to_string().contains("rig.toml"), "{}", err);
        }
    }

    #[test]
    fn opencv_yaml_parser_never_panics(e in edits(), cut in 0usize..2000) {
        let text = damage(INTRI, &e, cut);
        if let Err(err) = opencv_yaml::parse(&text) {
            prop_assert!(err.line >= 1);
        }
    }

    #[test]
    fn opencv_yaml_arbitrary_text(s in "\\PC{0,300}") {
        let _ = opencv_yaml::parse(&s);
    }
}
