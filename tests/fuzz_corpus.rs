//! The fuzzers' findings kept (issue 16): every committed input under `fuzz/corpus/<target>/`
//! (seeds and what `make fuzz` kept) and `fuzz/artifacts/<target>/` (inputs that once crashed,
//! fixed since) runs through the same function the fuzz target calls (src/fuzzing.rs), as an
//! ordinary test: no panic, and the accepted values keep their invariants.

use std::path::Path;

#[test]
fn every_committed_fuzz_input_replays_without_a_panic() {
    let fuzz = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let mut failures = Vec::new();
    for (name, run) in scancov::fuzzing::TARGETS {
        let mut seeds = 0;
        for kind in ["corpus", "artifacts"] {
            let dir = fuzz.join(kind).join(name);
            let Ok(entries) = std::fs::read_dir(&dir) else {
                continue;
            };
            for entry in entries {
                let path = entry.unwrap().path();
                let data = std::fs::read(&path).unwrap();
                if kind == "corpus" {
                    seeds += 1;
                }
                if std::panic::catch_unwind(|| run(&data)).is_err() {
                    failures.push(path.display().to_string());
                }
            }
        }
        assert!(
            seeds > 0,
            "fuzz/corpus/{name} holds no input: the target's seeds are missing"
        );
    }
    assert!(failures.is_empty(), "inputs that panic: {failures:#?}");
}

/// Every target names a fuzz target file, and none panics on the inputs every parser meets
/// first: nothing, and bytes that are no format at all.
#[test]
fn every_target_has_its_file_and_refuses_garbage() {
    let fuzz = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    for (name, run) in scancov::fuzzing::TARGETS {
        let target = std::fs::read_to_string(fuzz.join(format!("fuzz_targets/{name}.rs")))
            .unwrap_or_else(|e| panic!("fuzz/fuzz_targets/{name}.rs: {e}"));
        assert!(target.contains("scancov::fuzzing::"), "{name}: {target}");
        run(b"");
        run(b"\xff\xfe garbage \x00\n1 2 3\n");
    }
}
