//! `hal-sim` refuses bad arguments with one clear line, before it opens anything.

use std::process::Command;

fn refused(args: &[&str], needle: &str) {
    let o = Command::new(env!("CARGO_BIN_EXE_hal-sim"))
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
    refused(&["run", "--rate-hz", "5", "--duration", "1"], "rate 5 Hz");
    refused(
        &["run", "--max-misses", "0", "--duration", "1"],
        "--max-misses",
    );
    refused(&["run", "--duration=-1"], "--duration");
    refused(&["run", "--plant", "/nonexistent.toml"], "cannot read");
    refused(
        &["--instance", "no spaces please", "status"],
        "instance name",
    );
    refused(&["push", "--arm", "a", "--force", "1"], "--arm");
    refused(&["push", "--arm", "A"], "--force");
    refused(&["warp"], "unrecognized subcommand");
}
