//! The fuzzing harness's short pass (the long one is `scripts/fuzz.sh`, outside CI's budget):
//! every target of `diverwatch fuzz`, through the real binary, a few thousand mutated inputs
//! each; any input that panics fails the test, and is left in the crashes directory. The seed
//! is fixed: the same inputs every run (the first 3000 of the long run's million, so a failure
//! here is one the long run would have found, and can be made again alone).

mod support;
use support::*;

#[test]
fn every_decoder_of_outside_bytes_survives_a_short_fuzzing_pass() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("fuzz.json");
    let crashes = dir.path().join("crashes");
    let seed = "1";
    let out = diverwatch(&["fuzz", "--inputs", "3000", "--seed", seed, "--crashes", path_str(&crashes), "--json", path_str(&json)]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "seed {seed}:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let targets = report["targets"].as_array().unwrap();
    let names: Vec<&str> = targets.iter().map(|t| t["target"].as_str().unwrap()).collect();
    assert_eq!(names, ["stages", "topside", "acks", "mcap-read", "mcap-recover", "calibration", "config", "tokens", "webhooks", "ack-keys"]);
    for t in targets {
        assert_eq!(t["inputs"], 3000, "{t}");
        assert_eq!(t["panics"], 0, "{t}");
        assert!(t["seeds"].as_u64().unwrap() >= 1, "{t}");
    }
    // The message targets start from every kind of message the chain puts on the wire.
    assert!(targets[0]["seeds"].as_u64().unwrap() >= 10, "{}", targets[0]);
}
