//! `dppo export` end to end: an ONNX file and its golden vectors from a fresh checkpoint, the
//! same bytes twice, and a one-line error for a missing checkpoint. (That the file runs as the
//! Rust forward pass does is `dppo-export`'s own test, through tract.)

mod common;

use common::{dppo, tiny_run};

#[test]
fn export_writes_the_model_and_golden_vectors() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    tiny_run(&run);
    let onnx = dir.path().join("out/actor.onnx");
    let export = || {
        dppo()
            .args(["export", "--checkpoint"])
            .arg(&run)
            .arg("--onnx")
            .arg(&onnx)
            .output()
            .unwrap()
    };
    let o = export();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&onnx).unwrap();
    assert!(
        bytes.len() > 100_000,
        "the paper's actor holds ~250k weights"
    );
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("out/actor.vectors.json")).unwrap())
            .unwrap();
    let sets = v["sets"].as_array().unwrap();
    assert_eq!(sets.len(), 3);
    for s in sets {
        assert_eq!(s["actions"].as_array().unwrap().len(), 18);
        for (g, d) in [("proprio", 70), ("scan_clean", 441), ("history", 3500)] {
            assert_eq!(s["inputs"][g].as_array().unwrap().len(), d, "{g}");
        }
    }
    let again = export();
    assert!(again.status.success());
    assert_eq!(
        std::fs::read(&onnx).unwrap(),
        bytes,
        "same checkpoint, same file"
    );

    let o = dppo()
        .args(["export", "--checkpoint"])
        .arg(dir.path().join("missing"))
        .arg("--onnx")
        .arg(&onnx)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert_eq!(String::from_utf8_lossy(&o.stderr).trim().lines().count(), 1);
}
