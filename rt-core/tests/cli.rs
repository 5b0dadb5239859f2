//! `rt-core` refuses bad arguments with one clear line, before it opens anything.

use std::process::Command;

fn refused(args: &[&str], needle: &str) {
    let o = Command::new(env!("CARGO_BIN_EXE_rt-core"))
        .args(args)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert!(err.contains(needle), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
}

#[test]
fn bad_arguments_are_refused() {
    refused(&["--wait", "sometimes"], "invalid value");
    refused(&["--priority", "120"], "120");
    refused(&["--instance", "a/b"], "instance name");
    refused(&["--stats-every=-1"], "--stats-every");
    refused(
        &["--rate-hz", "5", "--instance", "rt-core-cli-test"],
        "rate 5 Hz",
    );
}
