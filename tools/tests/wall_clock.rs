//! The wall-clock group: the real-time split end to end, where the host's timing is part of what is tested —
//! hal-sim, supervisor and rt-core started as processes (the binaries cargo built for this test run) on hal-sim's
//! realtime clock, faults injected (SIGSTOP, kill -9, sensor faults, plan floods), timing measured, the soak run.
//!
//! Every test is in the module `wall_clock`, so that `.ci/run` runs this group as a step of its own
//! (`cargo test --workspace -- wall_clock::`) after the deterministic one (`-- --skip wall_clock::`); `cargo test
//! --workspace` runs both. A test that retries on a host that took too much of a run says so where it does.
//!
//! The tests run one at a time (they share two CPUs), each under its own instance, and check that nothing of it is
//! left in shared memory afterwards. The binaries are found beside `rt-launch`; `cargo test --workspace` builds
//! them (every process package has integration tests, so cargo builds its binary).

mod common;

mod wall_clock {
    use super::common;

    use common::Scratch;
    use common::calibration::{Truth, check_accuracy};
    use fbc_contract::{HalStatus, Plan, Telemetry};
    use fbc_process::ipc::{Instance, MOTORS, Subscriber};
    use iceoryx2::node::Node;
    use iceoryx2::service::ipc;
    use std::path::{Path, PathBuf};
    use std::process::{Child, Command, Output, Stdio};
    use std::sync::Mutex;
    use std::time::{Duration, Instant};
    use supervisor::plan::PlanBuilder;
    use supervisor::role::Role;
    use supervisor::soft_loop::SoftLoop;

    static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

    /// The most the host took of one vCPU within 250 ms while a run went on (steal time, `/proc/stat`). A run
    /// that went to a safe stop while the host took a vCPU for longer than the fault contract did not test fbc,
    /// and such a test says it was skipped instead of failing; a safe stop with no such theft still fails. (Seen on
    /// 2026-12-23, kernel 7.3: steal of 100–200 ms in one second, several times a minute, while both vCPUs were
    /// busy; the launchers now put hal-sim and rt-core on one CPU, docs/faults.md.)
    use fbc_process::procinfo::StealWatch;

    /// Says a test (or half of one) was skipped: on stderr, and into `skipped.txt` in cargo's scratch folder for
    /// integration tests, which `.ci/run` prints after the group, so that a skip is never read as a pass.
    fn skipped(message: &str) {
        use std::io::Write;
        eprintln!("SKIPPED {message}");
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
        let _ = std::fs::create_dir_all(dir);
        let path = dir.join("skipped.txt");
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
        {
            let _ = writeln!(f, "SKIPPED {message}");
        }
    }

    fn bin_dir() -> PathBuf {
        let dir = Path::new(env!("CARGO_BIN_EXE_rt-launch"))
            .parent()
            .unwrap()
            .to_path_buf();
        for b in ["hal-sim", "supervisor", "rt-core"] {
            assert!(
                dir.join(b).is_file(),
                "{} is missing: run the tests with `cargo test --workspace`, which builds every process binary",
                dir.join(b).display()
            );
        }
        dir
    }

    fn bin(name: &str) -> Command {
        Command::new(bin_dir().join(name))
    }

    fn scratch(name: &str) -> Scratch {
        Scratch::new(&format!("fbc-rt-{}-{name}", std::process::id()))
    }

    fn instance_name(tag: &str) -> String {
        format!("t{}-{tag}", std::process::id())
    }

    /// A started process, killed (SIGTERM, then SIGKILL) and reaped when dropped.
    struct Proc(Child);

    impl Proc {
        fn start(name: &str, args: &[&str], log: &Path) -> Proc {
            let f = std::fs::File::create(log).unwrap();
            Proc(
                bin(name)
                    .args(args)
                    .stdin(Stdio::null())
                    .stdout(f.try_clone().unwrap())
                    .stderr(f)
                    .spawn()
                    .unwrap(),
            )
        }

        fn terminate(&mut self) {
            // SAFETY: signal to our own, not yet reaped child.
            unsafe { libc::kill(self.0.id() as libc::pid_t, libc::SIGTERM) };
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(3) {
                if let Ok(Some(_)) = self.0.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }

    impl Drop for Proc {
        fn drop(&mut self) {
            if let Ok(None) = self.0.try_wait() {
                self.terminate();
            }
        }
    }

    /// hal-sim, supervisor and rt-core of one instance.
    struct Trio {
        instance: Instance,
        procs: Vec<Proc>,
        dir: Scratch,
    }

    impl Trio {
        fn start(tag: &str, extra_hal: &[&str]) -> Trio {
            Self::start_with(tag, extra_hal, &[])
        }

        /// With extra arguments for `hal-sim run` and for rt-core.
        fn start_with(tag: &str, extra_hal: &[&str], extra_rt: &[&str]) -> Trio {
            Self::start_full(tag, extra_hal, extra_rt, &[])
        }

        /// With extra arguments for `hal-sim run`, rt-core and `supervisor run`.
        fn start_full(
            tag: &str,
            extra_hal: &[&str],
            extra_rt: &[&str],
            extra_sup: &[&str],
        ) -> Trio {
            let name = instance_name(tag);
            let dir = scratch(tag);
            let mut hal = vec!["--instance", &name, "run", "--allow-degraded"];
            if !extra_hal.contains(&"--max-misses") {
                hal.extend_from_slice(&["--max-misses", "1000000"]);
            }
            hal.extend_from_slice(extra_hal);
            let mut rt = vec![
                "--instance",
                &name,
                "--allow-degraded",
                "--stats-every",
                "0",
            ];
            rt.extend_from_slice(extra_rt);
            let mut sup = vec!["--instance", &name, "run"];
            sup.extend_from_slice(extra_sup);
            let procs = vec![
                Proc::start("hal-sim", &hal, &dir.join("hal-sim.log")),
                Proc::start("supervisor", &sup, &dir.join("supervisor.log")),
                Proc::start("rt-core", &rt, &dir.join("rt-core.log")),
            ];
            let t = Trio {
                instance: Instance::new(&name).unwrap(),
                procs,
                dir,
            };
            t.wait_for(|s| s["rt_core"]["tick"].as_u64().unwrap_or(0) > 100);
            t
        }

        fn name(&self) -> &str {
            self.instance.name()
        }

        /// A subscriber of `node` (the test's own) to rt-core's telemetry, buffering as a recorder does.
        fn telemetry_sub(&self, node: &Node<ipc::Service>) -> Subscriber<Telemetry<MOTORS>> {
            self.instance
                .telemetry::<MOTORS>(node)
                .unwrap()
                .subscriber_builder()
                .buffer_size(fbc_process::ipc::record_buffer::<Telemetry<MOTORS>>())
                .create()
                .unwrap()
        }

        /// A subscriber of `node` to hal-sim's per-tick status, buffering as a recorder does.
        fn hal_status_sub(&self, node: &Node<ipc::Service>) -> Subscriber<HalStatus<MOTORS>> {
            self.instance
                .hal_status::<MOTORS>(node)
                .unwrap()
                .subscriber_builder()
                .buffer_size(fbc_process::ipc::record_buffer::<HalStatus<MOTORS>>())
                .create()
                .unwrap()
        }

        fn cli(&self, args: &[&str]) -> Output {
            bin("supervisor")
                .arg("--instance")
                .arg(self.name())
                .args(args)
                .output()
                .unwrap()
        }

        /// hal-sim's published tick, from its own status.
        fn hal_tick(&self) -> u64 {
            let o = bin("hal-sim")
                .args(["--instance", self.name(), "status"])
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
            v["tick"].as_u64().unwrap()
        }

        fn status(&self) -> serde_json::Value {
            let o = self.cli(&["status", "--json"]);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            serde_json::from_slice(&o.stdout).unwrap()
        }

        fn log(&self, name: &str) -> String {
            std::fs::read_to_string(self.dir.join(format!("{name}.log"))).unwrap_or_default()
        }

        fn wait_for(&self, mut ok: impl FnMut(&serde_json::Value) -> bool) -> serde_json::Value {
            let t0 = Instant::now();
            loop {
                let o = self.cli(&["status", "--json"]);
                if o.status.success() {
                    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
                    if ok(&v) {
                        return v;
                    }
                }
                assert!(
                    t0.elapsed() < Duration::from_secs(30),
                    "timed out; logs:\n{}\n{}\n{}",
                    self.log("hal-sim"),
                    self.log("supervisor"),
                    self.log("rt-core")
                );
                std::thread::sleep(Duration::from_millis(20));
            }
        }

        fn stop(mut self) {
            self.shut_down();
            assert_eq!(self.instance.leftover_files(), Vec::<PathBuf>::new());
        }

        fn shut_down(&mut self) {
            for p in self.procs.iter_mut().rev() {
                p.terminate();
            }
            self.procs.clear();
            self.instance.remove_dead_nodes();
            self.instance.remove_management_segment();
        }
    }

    impl Drop for Trio {
        // A failed test still stops its processes and clears its shared memory.
        fn drop(&mut self) {
            self.shut_down();
        }
    }

    /// `rt-jitter attach` finds the motor count of the system it is pointed at: here the paper's role for 12 arms,
    /// 72 motors (the services are typed by it, so an observer built for 18 opened none of them).
    #[test]
    fn rt_jitter_attaches_to_a_72_motor_system() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let files = scratch("jitter72-files");
        let (role, plant) = (files.join("role.toml"), files.join("plant.toml"));
        std::fs::write(&role, supervisor::role::paper_pattern_toml(12)).unwrap();
        std::fs::write(
            &plant,
            hal_sim::params::DEFAULT_PLANT_TOML.replacen("arms = 3", "arms = 12", 1),
        )
        .unwrap();
        let (role, plant) = (role.display().to_string(), plant.display().to_string());
        let trio = Trio::start_full(
            "jitter72",
            &["--plant", &plant],
            &["--motors", "72"],
            &["--role", &role],
        );
        let json = trio.dir.join("jitter.json");
        let o = Command::new(env!("CARGO_BIN_EXE_rt-jitter"))
            .args([
                "attach",
                "--instance",
                trio.name(),
                "--duration",
                "1",
                "--json",
            ])
            .arg(&json)
            .output()
            .unwrap();
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{out}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(out.contains("system: 72 motors"), "{out}");
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(r["system"]["motors"], 72);
        assert!(r["system"]["ticks"].as_u64().unwrap() > 0, "{out}");
    }

    fn summary(dir: &Path) -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
    }

    /// `rt-jitter attach` against a running system: a well-formed report from the processes' own stamps, the JSON
    /// and the histogram written, and nothing of the observer left in shared memory.
    #[test]
    fn rt_jitter_attach_reports_the_running_system() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let trio = Trio::start("jitter", &[]);
        let json = trio.dir.join("jitter.json");
        let png = trio.dir.join("jitter.png");
        let tick_before = trio.hal_tick();
        let o = Command::new(env!("CARGO_BIN_EXE_rt-jitter"))
            .args([
                "attach",
                "--instance",
                trio.name(),
                "--duration",
                "1.5",
                "--json",
            ])
            .arg(&json)
            .arg("--histogram")
            .arg(&png)
            .output()
            .unwrap();
        let hal_ticks = trio.hal_tick() - tick_before + 1;
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{out}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        for needle in [
            "T: hal-sim wake-up lateness",
            "R: rt-core response",
            "Rx: rt-core receive",
            "C: rt-core compute per cycle",
            "Tx: rt-core publish",
            "E: end to end",
            "Min",
            "p99.99",
            "deadline misses",
            "rt-core: SCHED_",
        ] {
            assert!(out.contains(needle), "{needle}: {out}");
        }
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let sys = &r["system"];
        let ticks = sys["ticks"].as_u64().unwrap();
        // 1.5 s at 10 kHz is 15 000 ticks. A loaded machine runs fewer (a debug build, whose plant step can take
        // longer than the period, beside a host that stalls: one CI run saw 2489), and the observer may drop statuses
        // it reads too late. So the figure is checked against hal-sim's own tick counter read just before and after
        // the observer ran: its window lies inside that span, and takes at least half of it (0.93–0.97 of it in local
        // runs; the rest is rt-jitter's start-up and exit, and the two status calls).
        eprintln!(
            "rt-jitter attach: {ticks} ticks observed, hal-sim advanced {hal_ticks} meanwhile"
        );
        assert!(ticks <= 16_000, "{ticks}");
        assert!(
            ticks <= hal_ticks && 2 * ticks >= hal_ticks,
            "{ticks} ticks observed, hal-sim advanced {hal_ticks} meanwhile"
        );
        let samples = sys["hal_wake_late"]["count"].as_u64().unwrap();
        assert!(
            samples <= ticks && samples > 0,
            "{samples} samples for {ticks} ticks"
        );
        assert!((sys["rate_hz"].as_f64().unwrap() - 10_000.0).abs() < 1.0);
        // the densest 100 ms of misses is part of them, and has a start time exactly when there is one
        let (misses, burst) = (
            sys["deadline_misses"].as_u64().unwrap(),
            sys["worst_burst_misses"].as_u64().unwrap(),
        );
        assert!(burst <= misses, "{sys}");
        assert_eq!(burst > 0, sys["worst_burst_from_s"].is_f64(), "{sys}");
        for k in [
            "hal_wake_late",
            "rt_core_response",
            "rt_core_compute",
            "rt_core_receive",
            "rt_core_publish",
            "end_to_end",
        ] {
            let s = &sys[k];
            let (min, p50, p99, max) = (
                s["min_us"].as_f64().unwrap(),
                s["p50_us"].as_f64().unwrap(),
                s["p99_us"].as_f64().unwrap(),
                s["max_us"].as_f64().unwrap(),
            );
            assert!(min <= p50 && p50 <= p99 && p99 <= max, "{k}: {s}");
            assert!(s["count"].as_u64().unwrap() > 1_000, "{k}: {s}");
        }
        // the response is the processes' own interval: positive, and far below a period at the median
        assert!(sys["rt_core_response"]["p50_us"].as_f64().unwrap() < 100.0);
        // its parts: each is a part of every record's response, so no part's median exceeds the response's
        let p50 = |k: &str| sys[k]["p50_us"].as_f64().unwrap();
        for part in ["rt_core_receive", "rt_core_compute", "rt_core_publish"] {
            assert!(p50(part) <= p50("rt_core_response"), "{part}: {sys}");
        }
        // the supervisor refreshes the plan every millisecond: a swap every 10 ticks
        assert!(sys["plan_swaps"].as_u64().unwrap() > ticks / 40, "{sys}");
        // every miss is put down to one cause
        let causes = &sys["miss_causes"];
        let sum: u64 = [
            "hal_woke_late",
            "hal_slow_step",
            "rt_core_slow",
            "rt_core_no_answer",
            "unknown",
        ]
        .iter()
        .map(|k| causes[k].as_u64().unwrap())
        .sum();
        assert_eq!(sum, sys["deadline_misses"].as_u64().unwrap(), "{sys}");
        assert!(r["granted"]["rt-core"]["policy"].is_string(), "{r}");
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        trio.stop();
    }

    /// `supervisor step` switches the running system, bumpless; a step the role lacks, a garbage argument and a
    /// request to an instance that does not run get one clear line and change nothing.
    #[test]
    fn step_changes_through_the_cli_and_bad_requests_are_refused() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let trio = Trio::start("cli", &[]);
        let before = trio.status();
        assert_eq!(before["step"], 1);
        assert_eq!(before["plan"]["rank"], 18);
        assert_eq!(before["hal_sim"]["mode"], "running");

        let o = trio.cli(&["step", "2"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(String::from_utf8_lossy(&o.stdout).contains("step 2 in force"));
        let after = trio.wait_for(|s| s["rt_core"]["step"] == 2);
        assert_eq!(after["step"], 2);
        assert!(after["plan"]["version"].as_u64() > before["plan"]["version"].as_u64());

        // Step 2 grips with nothing to grip: the grasp closes until the elbows reach their limits, which displace the
        // d modes in docs/control.md §6.9's order, dA − dC (d3), dA − dB (d2), the grasp (d1) last, and hold the arms off their
        // stretched pose, rank 18. Which elbow comes first is a race between three arms at a symmetric pose (this test
        // in a real-time run with 8 % misses, CI 2026-12-18, had B and C in one period and A in the next), and once
        // the grasp is displaced the other two may return their d modes (the held elbow stops the closing). So the
        // events are replayed in the order they were made: every elbow's substitution takes the lowest-priority d mode
        // not held at that moment, and at some moment all three were held.
        let elbows = ["elbow-A", "elbow-B", "elbow-C"];
        let replay = |x: &serde_json::Value| -> (bool, Vec<String>) {
            let mut held: Vec<(String, String)> = Vec::new(); // (limit, displaced)
            let mut all_three = false;
            for e in x["events"].as_array().into_iter().flatten() {
                let (limit, displaced) = (
                    e["limit"].as_str().unwrap_or("").to_string(),
                    e["displaced"].as_str().unwrap_or("").to_string(),
                );
                match e["kind"].as_str() {
                    Some("substitute") => {
                        if elbows.contains(&limit.as_str()) {
                            let expected = ["d3", "d2", "d1"]
                                .into_iter()
                                .find(|d| !held.iter().any(|h| h.1 == *d))
                                .unwrap_or("none");
                            assert_eq!(displaced, expected, "{limit}: {x}");
                        }
                        held.push((limit, displaced));
                    }
                    Some("release") => held.retain(|h| h.0 != limit),
                    _ => {}
                }
                all_three |= ["d1", "d2", "d3"]
                    .iter()
                    .all(|d| held.iter().any(|h| h.1 == *d));
            }
            (all_three, held.into_iter().map(|h| h.0).collect())
        };
        let engaged = trio.wait_for(|s| {
            let (all_three, _) = replay(&s["exceptions"]);
            all_three
                && s["exceptions"]["active"]
                    .as_array()
                    .is_some_and(|a| a.iter().any(|h| h["displaced"] == "d1"))
        });
        let x = &engaged["exceptions"];
        assert_eq!(x["rule"], "rank-safe");
        assert_eq!(engaged["plan"]["rank"], 18);
        let active = x["active"].as_array().unwrap();
        let (_, held) = replay(x);
        for a in active {
            assert!(held.iter().any(|l| a["limit"] == *l), "{x}");
        }
        let grasp_limit = active
            .iter()
            .find(|a| a["displaced"] == "d1")
            .and_then(|a| a["limit"].as_str())
            .unwrap();
        assert!(elbows.contains(&grasp_limit), "{x}");
        let o = trio.cli(&["status"]);
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            text.contains("d1") && text.contains(&format!("displaced by limit {grasp_limit}")),
            "{text}"
        );
        assert!(
            text.contains("exceptions (rank-safe rule, 5 limits)"),
            "{text}"
        );

        for (args, needle) in [
            (vec!["step", "9"], "has no step 9"),
            (vec!["step", "two"], "invalid value"),
        ] {
            let o = trio.cli(&args);
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
            assert!(err.contains(needle), "{args:?}: {err}");
            assert!(!err.contains("panicked"), "{err}");
        }
        let o = trio.cli(&["step", "9"]);
        assert_eq!(
            String::from_utf8_lossy(&o.stderr)
                .trim_end()
                .lines()
                .count(),
            1
        );
        assert_eq!(
            trio.status()["step"],
            2,
            "a refused request changes nothing"
        );

        // An instance nobody runs: refused, and nothing is created for it in shared memory.
        let ghost = Instance::new(&instance_name("ghost")).unwrap();
        let o = bin("supervisor")
            .args(["--instance", ghost.name(), "step", "2"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains("no running supervisor"), "{err}");
        let o = bin("hal-sim")
            .args([
                "--instance",
                ghost.name(),
                "push",
                "--arm",
                "A",
                "--force",
                "1",
            ])
            .output()
            .unwrap();
        assert!(String::from_utf8_lossy(&o.stderr).contains("no running hal-sim"));
        assert_eq!(ghost.leftover_files(), Vec::<PathBuf>::new());

        // hal-sim's own requests: a push on an arm that does not exist is refused, a good one accepted.
        let hal = |args: &[&str]| {
            bin("hal-sim")
                .args(["--instance", trio.name()])
                .args(args)
                .output()
                .unwrap()
        };
        let o = hal(&["push", "--arm", "D", "--force", "1"]);
        assert_eq!(o.status.code(), Some(2));
        assert!(String::from_utf8_lossy(&o.stderr).contains("the robot has 3 arms"));
        let o = hal(&["push", "--arm", "B", "--force", "1", "--duration", "0.05"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let o = hal(&["resume"]);
        assert!(String::from_utf8_lossy(&o.stderr).contains("not in the safe stop"));
        trio.stop();
    }

    fn latest_telemetry(
        sub: &fbc_process::ipc::Subscriber<Telemetry<MOTORS>>,
    ) -> Vec<Telemetry<MOTORS>> {
        let mut out = Vec::new();
        while let Ok(Some(t)) = sub.receive() {
            out.push(*t);
        }
        out
    }

    /// Plans that fail validation — a NaN, a bad checksum, a wrong motor count, an old version — are refused while the
    /// old plan stays in force; a valid successor is used from a cycle boundary on; a plan type of another size cannot
    /// even be published on the service.
    #[test]
    fn malformed_plans_are_refused_and_the_old_plan_stays() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let trio = Trio::start("plans", &[]);
        // The supervisor goes, so that only this test publishes plans from now on.
        let o = trio.cli(&["shutdown"]);
        assert!(o.status.success());
        std::thread::sleep(Duration::from_millis(200));

        let node = trio.instance.node("test-publisher").unwrap();
        let plans = trio.instance.plan::<MOTORS>(&node).unwrap();
        let publisher = plans.publisher_builder().create().unwrap();
        let states = trio
            .instance
            .motor_state::<MOTORS>(&node)
            .unwrap()
            .subscriber_builder()
            .create()
            .unwrap();
        let tel = trio.telemetry_sub(&node);
        let wait_tel = |pred: &dyn Fn(&Telemetry<MOTORS>) -> bool| -> Vec<Telemetry<MOTORS>> {
            let t0 = Instant::now();
            let mut seen = Vec::new();
            loop {
                let batch = latest_telemetry(&tel);
                let done = batch.iter().any(pred);
                seen.extend(batch);
                if done {
                    return seen;
                }
                assert!(
                    t0.elapsed() < Duration::from_secs(5),
                    "timed out: {}",
                    trio.log("rt-core")
                );
                std::thread::sleep(Duration::from_millis(5));
            }
        };
        let last = *wait_tel(&|_| true).last().unwrap();
        let refused_before = last.plans_refused;
        let state = {
            let t0 = Instant::now();
            loop {
                if let Ok(Some(s)) = states.receive() {
                    break *s;
                }
                assert!(t0.elapsed() < Duration::from_secs(5), "no motor state");
                std::thread::sleep(Duration::from_millis(1));
            }
        };
        // A valid plan of our own, built like the supervisor's at the current state, continuing its numbering.
        let builder = PlanBuilder::new(Role::paper(), 1e-4).unwrap();
        let soft = SoftLoop::<MOTORS>::start_at_version(
            builder,
            1,
            &state,
            state.tick as f64 * 1e-4,
            last.plan_version + 1,
        )
        .unwrap();
        let running = Box::new(*soft.plan());
        running.validate().unwrap();
        let v0 = running.header.version;
        let publish = |p: &Plan<MOTORS>| {
            let s = publisher.loan_uninit().unwrap();
            s.write_payload(*p).send().unwrap();
        };
        publish(&running);
        wait_tel(&|t| t.plan_version == v0);

        let mut bad: Vec<(&str, Box<Plan<MOTORS>>)> = Vec::new();
        let mut p = running.clone();
        p.header.version = v0 + 1;
        p.gain.cols[3][4] = f64::NAN;
        p.seal();
        bad.push(("a NaN in K", p));
        let mut p = running.clone();
        p.header.version = v0 + 1;
        p.seal();
        p.gain.cols[0][0] += 1.0;
        bad.push(("a bad checksum", p));
        let mut p = running.clone();
        p.header.version = v0 + 1;
        p.header.motors = 12;
        p.seal();
        bad.push(("a wrong motor count", p));
        let mut p = running.clone();
        p.header.version = v0;
        p.seal();
        bad.push(("an old version", p));
        for (k, (what, plan)) in bad.iter().enumerate() {
            publish(plan);
            let want = refused_before + k as u64 + 1;
            let seen = wait_tel(&|t| t.plans_refused >= want);
            assert!(
                seen.iter().all(|t| t.plan_version == v0),
                "{what}: the old plan must stay in force"
            );
        }
        // The reporter thread writes the refusals within its 10-ms poll.
        let t0 = Instant::now();
        let needles = ["not finite", "checksum", "motors", "not newer"];
        let log = loop {
            let log = trio.log("rt-core");
            if needles.iter().all(|n| log.contains(n)) || t0.elapsed() > Duration::from_secs(3) {
                break log;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        for needle in needles {
            assert!(
                log.contains(needle),
                "rt-core's log names the refusal ({needle}):\n{log}"
            );
        }

        // A valid successor: every record is either the old plan or the new, and once new, new.
        let mut good = running.clone();
        good.header.version = v0 + 7;
        good.seal();
        good.validate().unwrap();
        publish(&good);
        let seen = wait_tel(&|t| t.plan_version == v0 + 7);
        let first_new = seen.iter().position(|t| t.plan_version == v0 + 7).unwrap();
        assert!(seen[..first_new].iter().all(|t| t.plan_version == v0));
        let more = wait_tel(&|t| t.tick > seen.last().unwrap().tick + 100);
        assert!(more.iter().all(|t| t.plan_version == v0 + 7));
        assert!(
            more.iter().all(|t| t.heap_allocs == 0),
            "the loop allocates nothing"
        );

        // Another plan size is another type: the service refuses it at open.
        assert!(trio.instance.plan::<12>(&node).is_err());
        drop((states, publisher, tel, plans, node));
        trio.stop();
    }

    /// Issue 7 item 5: plans under stress. With rt-core at 10 kHz, a test publisher sends plans as fast as it can for
    /// two seconds — every fifth one defective (a NaN, a bad checksum, an old version, a torn copy) — while the
    /// telemetry is watched: every plan rt-core runs is one of the valid ones, versions only increase, the defective
    /// ones are refused, and every swap reports its intake time (the hard loop's atomic exchange; the validation is
    /// the plan-intake thread's). The misses in a quiet, a loaded and the flooded window are printed, not asserted:
    /// how many there are is the host's, which a benchmark measures, not a test.
    #[test]
    fn plans_published_as_fast_as_possible_are_swapped_whole_and_never_torn() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        // hal-sim and rt-core at SCHED_FIFO, each on its own CPU, so that the publisher
        // (an ordinary thread at 100 % of a CPU) competes for the CPUs only with what the real-time threads leave.
        let trio = Trio::start_with(
            "stress",
            &["--priority", "85", "--cpu", "0"],
            &["--priority", "80", "--cpu", "1"],
        );
        let o = trio.cli(&["shutdown"]);
        assert!(o.status.success());
        std::thread::sleep(Duration::from_millis(200));
        let node = trio.instance.node("test-publisher").unwrap();
        let publisher = trio
            .instance
            .plan::<MOTORS>(&node)
            .unwrap()
            .publisher_builder()
            .create()
            .unwrap();
        // A publisher tells rt-core's plan-intake thread that a plan is there, as the supervisor does; one that does
        // not is served too, within the thread's fallback wait of a millisecond.
        let notifier = trio
            .instance
            .plan_event(&node)
            .unwrap()
            .notifier_builder()
            .create()
            .unwrap();
        let states = trio
            .instance
            .motor_state::<MOTORS>(&node)
            .unwrap()
            .subscriber_builder()
            .create()
            .unwrap();
        let tel = trio.telemetry_sub(&node);
        let hal = trio.hal_status_sub(&node);
        let hal_misses = || {
            let t0 = Instant::now();
            loop {
                let mut last = None;
                while let Ok(Some(h)) = hal.receive() {
                    last = Some(h.misses);
                }
                if let Some(m) = last {
                    return m;
                }
                assert!(t0.elapsed() < Duration::from_secs(5), "no hal status");
                std::thread::sleep(Duration::from_millis(1));
            }
        };
        let t0 = Instant::now();
        let (state, last) = loop {
            let batch = latest_telemetry(&tel);
            if let (Ok(Some(s)), Some(t)) = (states.receive(), batch.last()) {
                break (*s, *t);
            }
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "no state or telemetry"
            );
            std::thread::sleep(Duration::from_millis(1));
        };
        let builder = PlanBuilder::new(Role::paper(), 1e-4).unwrap();
        let soft = SoftLoop::<MOTORS>::start_at_version(
            builder,
            1,
            &state,
            state.tick as f64 * 1e-4,
            last.plan_version + 1,
        )
        .unwrap();
        let mut plan = Box::new(*soft.plan());
        plan.validate().unwrap();

        // Three windows of two seconds: quiet; this thread doing the flood's work (sealing and copying plans) without
        // publishing them, to see what its load alone costs on two shared CPUs; and the flood itself.
        let refused_0 = last.plans_refused;
        let mut valid = std::collections::BTreeSet::new();
        let mut defective = std::collections::BTreeSet::new();
        let mut records = Vec::new();
        let mut version = plan.header.version;
        let mut sink = plan.clone();
        let mut window = |publish: bool| -> (u64, u64) {
            let misses = hal_misses();
            let mut sent = 0u64;
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(2) {
                version += 1;
                plan.header.version = version;
                // a harmless, version-dependent change, so that a torn mix of two plans cannot pass as either
                plan.header.built_ns = version.wrapping_mul(0x9e37_79b9_7f4a_7c15);
                plan.seal();
                let mut p = plan.clone();
                if version.is_multiple_of(5) {
                    match (version / 5) % 4 {
                        0 => {
                            p.gain.cols[2][7] = f64::NAN;
                            p.seal();
                        }
                        1 => p.header.checksum ^= 1 << (version % 64),
                        2 => {
                            p.header.version = last.plan_version;
                            p.seal();
                        }
                        _ => {
                            // a torn copy: part of the gain from another plan
                            for c in 9..MOTORS {
                                p.gain.cols[c][0] += 1e-3;
                            }
                        }
                    }
                }
                if !publish {
                    *sink = **std::hint::black_box(&p);
                    continue;
                }
                if version.is_multiple_of(5) {
                    defective.insert(version);
                } else {
                    valid.insert(version);
                }
                let s = publisher.loan_uninit().unwrap();
                s.write_payload(*p).send().unwrap();
                let _ = notifier.notify();
                sent += 1;
                if sent.is_multiple_of(64) {
                    records.extend(latest_telemetry(&tel));
                }
            }
            (hal_misses() - misses, sent)
        };
        std::thread::sleep(Duration::from_secs(2));
        let quiet = {
            let m = hal_misses();
            std::thread::sleep(Duration::from_secs(2));
            hal_misses() - m
        };
        let (loaded, _) = window(false);
        latest_telemetry(&tel);
        let (flooded, sent) = window(true);
        std::thread::sleep(Duration::from_millis(50));
        records.extend(latest_telemetry(&tel));
        let used: std::collections::BTreeSet<u64> =
            records.iter().map(|t| t.plan_version).collect();
        let refused = records.last().unwrap().plans_refused - refused_0;
        eprintln!(
            "{sent} plans in 2 s ({:.0}/s), {} distinct plans run over {} cycles, {refused} refused; hal-sim misses per 2 s: {quiet} quiet, {loaded} under the load without publishing, {flooded} under the flood",
            sent as f64 / 2.0,
            used.len(),
            records.len(),
        );
        assert!(
            used.len() > 1000,
            "rt-core swapped plans throughout: {}",
            used.len()
        );
        assert!(
            used.iter()
                .all(|v| *v <= last.plan_version || valid.contains(v)),
            "a defective plan ran: {:?}",
            used.iter().find(|v| defective.contains(v))
        );
        assert!(
            records
                .windows(2)
                .all(|w| w[1].plan_version >= w[0].plan_version),
            "versions only increase"
        );
        assert!(
            refused > 0,
            "defective plans reached rt-core and were refused"
        );
        assert!(records.iter().all(|t| t.heap_allocs == 0));
        // The plans' only cost to the hard loop is their intake after a command, which each record reports for the
        // plans taken after the cycle before: wherever the plan in use changed between consecutive cycles, it is there.
        let mut intake: Vec<u64> = Vec::new();
        for w in records.windows(2) {
            if w[1].cycle == w[0].cycle + 1 && w[1].plan_version != w[0].plan_version {
                assert!(
                    w[1].intake_ns > 0,
                    "a swap with no intake time: {:?}",
                    w[1].cycle
                );
                intake.push(w[1].intake_ns);
            }
        }
        assert!(!intake.is_empty());
        // States rt-core never answered (a tick skipped between consecutive cycles), and how many of them came right
        // after an intake longer than half a period: those are the ones a plan could have cost.
        let skips: Vec<&[Telemetry<MOTORS>]> = records
            .windows(2)
            .filter(|w| w[1].cycle == w[0].cycle + 1 && w[1].tick > w[0].tick + 1)
            .collect();
        let after_long_intake = skips.iter().filter(|w| w[1].intake_ns > 50_000).count();
        let long_intakes = intake.iter().filter(|&&n| n > 50_000).count();
        eprintln!(
            "under the flood rt-core skipped {} states, {after_long_intake} of them right after one of the {long_intakes} intakes longer than 50 µs",
            skips.len()
        );
        intake.sort_unstable();
        eprintln!(
            "plan intake per swap under the flood: p50 {:.2} µs, p99 {:.2} µs, max {:.2} µs over {} swaps",
            intake[intake.len() / 2] as f64 / 1e3,
            intake[intake.len() * 99 / 100] as f64 / 1e3,
            intake[intake.len() - 1] as f64 / 1e3,
            intake.len()
        );
        // The misses are printed, not asserted: on this shared host they are timing figures (the rule: benchmarks
        // measure, tests check behaviour). Measured per 2 s, quiet / loaded / flood, with the processes pinned and the
        // plan-intake thread: 12/2/13, 12/15/1, 26/24/6.
        drop((states, publisher, notifier, tel, hal, node));
        trio.stop();
    }

    /// After every process of an instance is killed with SIGKILL, a new launch under the same name starts cleanly,
    /// and a second instance beside it does not see the first.
    #[test]
    fn a_launch_after_kill_9_starts_cleanly_and_instances_do_not_cross() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let mut trio = Trio::start("kill9", &[]);
        for p in &mut trio.procs {
            let _ = p.0.kill();
            let _ = p.0.wait();
        }
        trio.procs.clear();
        let name = trio.name().to_string();
        drop(trio);
        let again = Trio::start("kill9", &[]);
        assert_eq!(again.name(), name);
        assert_eq!(again.status()["hal_sim"]["mode"], "running");
        let other = Trio::start("beside", &[]);
        let (a, b) = (again.status(), other.status());
        assert_eq!(a["step"], 1);
        assert_eq!(b["step"], 1);
        let o = other.cli(&["step", "3"]);
        assert!(o.status.success());
        other.wait_for(|s| s["rt_core"]["step"] == 3);
        assert_eq!(
            again.status()["step"],
            1,
            "the step change of one instance is not seen by the other"
        );
        other.stop();
        again.stop();
    }

    /// Issue 7 item 1: the supervisor killed with SIGKILL mid-run. rt-core keeps running on the last valid plan
    /// (hal-sim stays running, the plan version stands still); a restarted supervisor rejoins the same instance, takes
    /// over the step rt-core runs, publishes above its version, and the torque does not jump at the handover.
    #[test]
    fn a_killed_supervisor_leaves_the_last_plan_in_force_and_a_new_one_takes_over() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let mut trio = Trio::start("supkill", &[]);
        let o = trio.cli(&["step", "3"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let switched = trio.wait_for(|s| s["rt_core"]["step"] == 3);
        let tick0 = switched["rt_core"]["tick"].as_u64().unwrap();
        let node = trio.instance.node("observer").unwrap();
        let tel = trio.telemetry_sub(&node);
        // Step 3 with no object: the grip closes the empty hand, the elbow limits engage (0.18 s after the switch in
        // the in-process run) and elbow-B releases (0.48 s). The kill comes after that, so that the window below sees
        // the handover and not a release the new supervisor makes, rightly, at once: 1 s of the plant's time, not of
        // the wall's, since on a busy host hal-sim's clock falls behind (a 1-s sleep let the kill fall inside that
        // transient, with steps of 1.5e-4 N·m).
        let t0 = Instant::now();
        while latest_telemetry(&tel)
            .last()
            .is_none_or(|t| t.tick < tick0 + 10_000)
        {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "the plant's clock stalls"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        latest_telemetry(&tel);
        let before = trio.status();
        let safe_stops = before["hal_sim"]["safe_stops"].as_u64().unwrap();

        // kill -9 the supervisor (our own child, by its pid)
        latest_telemetry(&tel);
        let sup = &mut trio.procs[1].0;
        let _ = sup.kill();
        let _ = sup.wait();
        let mut orphaned = Vec::new();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_millis(800) {
            orphaned.extend(latest_telemetry(&tel));
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(
            orphaned.len() > 1000,
            "rt-core kept cycling: {}",
            orphaned.len()
        );
        // (the first records may still carry plans published just before the kill reached it)
        let settled = &orphaned[500..];
        let version = settled[0].plan_version;
        assert!(
            settled
                .iter()
                .all(|t| t.plan_version == version && t.step == 3),
            "the last valid plan stays in force"
        );
        assert!(orphaned.windows(2).all(|w| w[1].tick > w[0].tick));
        // the plan's age is reported
        let t1 = Instant::now();
        while !trio.log("rt-core").contains("no new plan for")
            && t1.elapsed() < Duration::from_secs(2)
        {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(
            trio.log("rt-core").contains("no new plan for"),
            "{}",
            trio.log("rt-core")
        );

        // a new supervisor on the same instance
        let log = trio.dir.join("supervisor-2.log");
        trio.procs[1] = Proc::start("supervisor", &["--instance", trio.name(), "run"], &log);
        let mut records: Vec<Telemetry<MOTORS>> = orphaned[orphaned.len() - 200..].to_vec();
        let t0 = Instant::now();
        let first_new = loop {
            records.extend(latest_telemetry(&tel));
            if let Some(k) = records.iter().position(|t| t.plan_version > version) {
                break k;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "no plan from the new supervisor; its log:\n{}",
                std::fs::read_to_string(&log).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(2));
        };
        // 50 cycles after the handover, to see its effect
        let t1 = Instant::now();
        while records.len() < first_new + 50 && t1.elapsed() < Duration::from_secs(5) {
            records.extend(latest_telemetry(&tel));
            std::thread::sleep(Duration::from_millis(2));
        }
        let after = trio.wait_for(|s| s["plan"]["version"].as_u64() > Some(version));
        assert_eq!(
            after["step"], 3,
            "the new supervisor took over rt-core's step"
        );
        assert_eq!(after["hal_sim"]["safe_stops"].as_u64().unwrap(), safe_stops);
        let jump = |range: std::ops::Range<usize>| -> f64 {
            records[range]
                .windows(2)
                .map(|w| {
                    w[0].tau
                        .iter()
                        .zip(&w[1].tau)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0f64, f64::max)
                })
                .fold(0.0f64, f64::max)
        };
        let before_jump = jump(first_new - 100..first_new);
        let handover = jump(first_new - 1..(first_new + 50).min(records.len()));
        eprintln!(
            "largest torque step between cycles: {before_jump:.2e} N·m before, {handover:.2e} N·m at the handover"
        );
        // The bound: 1e-4 N·m (0.1 % of τ_max) between two cycles across the handover. Measured 4.6e-11 to 3.0e-10
        // over 10 runs with the kill 1 s of plant time after the switch (2026-12-13, a host on which a 1-s wall-clock
        // wait failed 4 runs in 10, at up to 2.4e-3); earlier 8.4e-11 to 3.4e-10 over 6 runs with the kill 1 s after
        // the switch (rounding: the law is continued exactly); with the kill 0.3 s
        // after it, inside the limits' own transient, 3.8e-6 to 8.3e-6 over 14 runs, and once 1.6e-4 when the new
        // supervisor's first release fell in the window. Before the takeover inherited the GR command and the limits
        // in force it was 2.6e-3 (the grip's ramp restarted at 0) and, with the GR command kept but the limits
        // dropped, 0.11 (saturated: the grip pulled the empty hand into the elbows' stretched pose). With the limits
        // re-chosen by the rule instead of kept in their rows, and the references latched afresh, it was 0.105 in 4
        // of 15 runs.
        assert!(
            handover < 1e-4,
            "torque jump {handover} N·m at the handover"
        );
        drop((tel, node));
        trio.stop();
    }

    /// Issue 7 item 3: hal-sim killed with SIGKILL mid-run. rt-core sees the state stop, says so, and publishes no
    /// command that nobody would read; a new hal-sim on the same instance (its ticks start again at 0) is answered at
    /// once, the observers re-primed from its measured state.
    #[test]
    fn a_killed_hal_sim_stops_the_commands_and_a_new_one_is_answered() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let mut trio = Trio::start("halkill", &[]);
        let node = trio.instance.node("observer").unwrap();
        let tel = trio.telemetry_sub(&node);
        std::thread::sleep(Duration::from_millis(300));
        latest_telemetry(&tel);
        let hal = &mut trio.procs[0].0;
        let _ = hal.kill();
        let _ = hal.wait();
        // what was in flight when it died
        std::thread::sleep(Duration::from_millis(300));
        let last_tick = latest_telemetry(&tel).last().map(|t| t.tick);
        // then nothing: rt-core answers states, and none come
        std::thread::sleep(Duration::from_millis(300));
        let silent = latest_telemetry(&tel);
        assert!(
            silent.is_empty(),
            "{} commands with no hal-sim",
            silent.len()
        );
        assert!(
            trio.procs[2].0.try_wait().unwrap().is_none(),
            "rt-core keeps running"
        );
        let log = trio.log("rt-core");
        assert!(log.contains("no motor state since tick"), "{log}");

        let hal_log = trio.dir.join("hal-sim-2.log");
        trio.procs[0] = Proc::start(
            "hal-sim",
            &[
                "--instance",
                trio.name(),
                "run",
                "--max-misses",
                "1000000",
                "--allow-degraded",
            ],
            &hal_log,
        );
        let t0 = Instant::now();
        let resumed = loop {
            let t = latest_telemetry(&tel);
            if let Some(r) = t.iter().find(|r| last_tick.is_none_or(|k| r.tick < k)) {
                break *r;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "rt-core did not answer the new hal-sim; logs:\n{}\n{}",
                trio.log("rt-core"),
                std::fs::read_to_string(&hal_log).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(5));
        };
        assert!(resumed.tau.iter().all(|t| t.is_finite()));
        let t1 = Instant::now();
        while !trio.log("rt-core").contains("re-primed") && t1.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(
            trio.log("rt-core").contains("motor state back at tick"),
            "{}",
            trio.log("rt-core")
        );
        assert!(
            trio.log("rt-core").contains("re-primed"),
            "{}",
            trio.log("rt-core")
        );
        drop((tel, node));
        trio.stop();
    }

    /// The pids of `parent`'s children whose command name is `name`.
    fn children_named(parent: u32, name: &str) -> Vec<libc::pid_t> {
        fbc_process::procinfo::children_named(parent as i32, name)
    }

    /// One run of the main job at `rate` Hz for 1.5 s with rt-core stopped (SIGSTOP, as a host that takes its CPU away)
    /// for `stop_ms` half a second after the drives engaged; returns the exit status, stdout, stderr and summary.
    fn main_job_with_rt_core_stopped(
        dir: &Path,
        rate: &str,
        stop_ms: u64,
    ) -> (Option<i32>, String, String, serde_json::Value) {
        let name = instance_name(&format!("main{rate}-{stop_ms}"));
        let out = dir.join(format!("{rate}-{stop_ms}"));
        let _ = std::fs::remove_dir_all(&out);
        let stdout = std::fs::File::create(dir.join("stdout.txt")).unwrap();
        let stderr = std::fs::File::create(dir.join("stderr.txt")).unwrap();
        let mut launch = Command::new(env!("CARGO_BIN_EXE_rt-launch"))
            .args([
                "--rate-hz",
                rate,
                "--duration",
                "1.5",
                "--instance",
                &name,
                "--out",
            ])
            .arg(&out)
            .stdin(Stdio::null())
            .stdout(stdout)
            .stderr(stderr)
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        let rt_core = loop {
            if let Some(&p) = children_named(launch.id(), "rt-core").first() {
                break p;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "rt-launch started no rt-core"
            );
            std::thread::sleep(Duration::from_millis(10));
        };
        // Into the run: hal-sim counts misses only once rt-core's first command has engaged the drives.
        let hal_log = out.join("logs/hal-sim.log");
        while !std::fs::read_to_string(&hal_log)
            .unwrap_or_default()
            .contains("first command at tick")
        {
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "the drives were never engaged"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_millis(500));
        // SAFETY: signals to rt-launch's child, found by pid under rt-launch and still running.
        unsafe { libc::kill(rt_core, libc::SIGSTOP) };
        std::thread::sleep(Duration::from_millis(stop_ms));
        unsafe { libc::kill(rt_core, libc::SIGCONT) };
        let status = launch.wait().unwrap();
        let printed = std::fs::read_to_string(dir.join("stdout.txt")).unwrap();
        let said = std::fs::read_to_string(dir.join("stderr.txt")).unwrap();
        let s = summary(&out);
        (status.code(), printed, said, s)
    }

    /// The fault contract is a time: 20 ms without a fresh command, at any rate. On the main job, rt-core stopped for
    /// 5 ms mid-run (50 periods at 10 kHz, where the old contract of 20 periods stopped the robot) is ridden out — no
    /// safe stop, exit 0 — and stopped for 60 ms ends in a safe stop: exit status 3, a message naming the time and
    /// the steps whose figures are void, the time in `summary.json`. At 1 kHz and at 10 kHz alike.
    ///
    /// Retry, stated: a 5-ms run that still went to a safe stop had rt-core's CPU taken by the host for 15 ms more
    /// than the test took it, which this test cannot prevent; such a run is made again, up to three times, and each
    /// retry is printed. If all three stop and the host's steal time shows it took 20 ms or more of a vCPU, the 5-ms
    /// half says it was skipped (`StealWatch`); the 60-ms half runs regardless.
    #[test]
    fn the_main_job_rides_out_5_ms_of_rt_core_stopped_and_stops_on_60_ms() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let dir = scratch("mainstop");
        for rate in ["1000", "10000"] {
            let mut attempt = 1;
            let mut stolen = 0.0f64;
            let (code, printed, said, s) = loop {
                let watch = StealWatch::start();
                let run = main_job_with_rt_core_stopped(&dir, rate, 5);
                stolen = stolen.max(watch.finish());
                if run.0 == Some(3) && attempt < 3 {
                    eprintln!(
                        "{rate} Hz, rt-core stopped 5 ms: a safe stop anyway (attempt {attempt}, the host): {}",
                        run.2
                    );
                    attempt += 1;
                    continue;
                }
                break run;
            };
            // 5 ms of the test's and 15 ms of the host's make the contract's 20
            if code == Some(3) && stolen >= 20.0 {
                skipped(&format!(
                    "the_main_job_rides_out… ({rate} Hz, 5 ms): every attempt went to a safe stop and the host took \
                     {stolen:.0} ms from one vCPU within 250 ms (steal time in /proc/stat): this host cannot show \
                     the ride-through"
                ));
            } else {
                assert_eq!(
                    code,
                    Some(0),
                    "{rate} Hz, 5 ms (most stolen by the host: {stolen:.0} ms): {printed}\n{said}"
                );
                let report = &s["realtime"];
                assert_eq!(report["safe_stops"], 0, "{rate} Hz, 5 ms: {report}");
                assert_eq!(report["stop_after_ms"], 20.0, "{report}");
                assert_eq!(s["safe_stop_s"], serde_json::Value::Null);
                assert_eq!(s["void_steps"], serde_json::json!([]));
                assert!(
                    printed.contains("the paper's claims:"),
                    "{rate} Hz: {printed}"
                );
            }

            let (code, printed, said, s) = main_job_with_rt_core_stopped(&dir, rate, 60);
            assert_eq!(code, Some(3), "{rate} Hz, 60 ms: {printed}\n{said}");
            let report = &s["realtime"];
            assert!(report["safe_stops"].as_u64().unwrap() >= 1, "{report}");
            let at = s["safe_stop_s"].as_f64().unwrap();
            assert!(at > 0.0 && at < 1.5, "{s}");
            assert_eq!(report["first_safe_stop_s"], s["safe_stop_s"]);
            assert_eq!(s["void_steps"], serde_json::json!([1]), "{s}");
            let claims = s["claims"].as_array().unwrap();
            assert!(!claims.is_empty());
            for c in claims {
                assert_eq!(c["void"], true, "{c}");
                assert_eq!(c["pass"], false, "{c}");
            }
            assert!(
                said.contains(&format!("safe stop at t = {at:.3} s"))
                    && said.contains("step 1 are void")
                    && said.contains("Exit status 3"),
                "{rate} Hz: {said}"
            );
            assert!(
                printed.contains("warning: hal-sim went to its safe stop at about t = ")
                    && printed.contains("no fresh command for 20.0 ms"),
                "{printed}"
            );
            let hal_log =
                std::fs::read_to_string(dir.join(format!("{rate}-60/logs/hal-sim.log"))).unwrap();
            assert!(
                hal_log.contains("SAFE STOP") && hal_log.contains("no fresh command for 20.0 ms"),
                "{hal_log}"
            );
            // The default placement shares a CPU, where hal-sim steps the plant ahead of the tick (rt-core on
            // events): the safe stop above was judged on that path, which took the ticks before it.
            if fbc_tools::realtime::default_cpus().is_some() {
                assert!(
                    printed.contains("event wait; hal-sim and rt-core on CPU"),
                    "{printed}"
                );
                let ahead: u64 = hal_log
                    .split(" ticks stepped ahead")
                    .next()
                    .and_then(|head| head.rsplit(' ').next())
                    .and_then(|n| n.parse().ok())
                    .unwrap_or_else(|| panic!("no steps ahead counted: {hal_log}"));
                assert!(ahead > 0, "{hal_log}");
            }
        }
    }

    /// A process that dies in lockstep is reported within a second, never waited on: rt-core killed (SIGKILL) in the
    /// middle of a lockstep run, the launcher ends within a second with exit status 2 and a line naming rt-core, and
    /// leaves nothing of the instance behind. (Wall clock: the bound is a time.)
    #[test]
    fn a_dead_process_in_lockstep_is_reported_within_a_second() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let dir = scratch("lsdead");
        let name = instance_name("lsdead");
        let mut launch = Command::new(env!("CARGO_BIN_EXE_rt-launch"))
            .args([
                "--clock",
                "lockstep",
                "--duration",
                "600",
                "--instance",
                &name,
                "--out",
            ])
            .arg(dir.join("out"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        let rt_core = loop {
            if let Some(&p) = children_named(launch.id(), "rt-core").first() {
                break p;
            }
            assert!(t0.elapsed() < Duration::from_secs(20), "no rt-core");
            std::thread::sleep(Duration::from_millis(10));
        };
        let hal_log = dir.join("out/logs/hal-sim.log");
        while !std::fs::read_to_string(&hal_log)
            .unwrap_or_default()
            .contains("first command at tick")
        {
            assert!(t0.elapsed() < Duration::from_secs(20), "lockstep never ran");
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_millis(500));
        // SAFETY: a signal to rt-launch's child, found by pid under rt-launch and still running.
        unsafe { libc::kill(rt_core, libc::SIGKILL) };
        let killed = Instant::now();
        let status = loop {
            if let Some(s) = launch.try_wait().unwrap() {
                break s;
            }
            assert!(
                killed.elapsed() < Duration::from_secs(10),
                "rt-launch still waits 10 s after rt-core died"
            );
            std::thread::sleep(Duration::from_millis(5));
        };
        let took = killed.elapsed();
        let mut err = String::new();
        use std::io::Read;
        launch
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut err)
            .unwrap();
        eprintln!(
            "rt-launch ended {:.0} ms after rt-core died",
            took.as_secs_f64() * 1e3
        );
        assert_eq!(status.code(), Some(2), "{err}");
        assert!(err.contains("rt-core exited"), "{err}");
        assert!(took < Duration::from_secs(1), "{took:?}: {err}");
        let instance = Instance::new(&name).unwrap();
        assert_eq!(instance.live_nodes(), Vec::<String>::new());
        assert_eq!(instance.leftover_files(), Vec::<PathBuf>::new());
    }

    /// rt-core itself stalled (SIGSTOP for 60 ms, twenty times, as a host that takes its CPU away): hal-sim kept
    /// publishing, so rt-core reports each gap as states it skipped, never as "hal-sim is gone", and answers again.
    /// Before, a stall that fell between rt-core's look for a state and its clock read was logged as a lost hal-sim
    /// that came back one tick later. A stall is owed a report only if hal-sim, read from its status records, published
    /// more than the stale timeout's worth of states while rt-core was stopped: a CI run on a loaded host had hal-sim
    /// itself silent for 5 ms just before one stop, and 199–630 of the 600 ticks per stop.
    #[test]
    fn a_stalled_rt_core_reports_the_states_it_skipped_not_a_lost_hal_sim() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let trio = Trio::start("rtstall", &[]);
        let node = trio.instance.node("observer").unwrap();
        let tel = trio.telemetry_sub(&node);
        let hal = trio.hal_status_sub(&node);
        // hal-sim's newest tick, as its status records tell
        let newest_hal_tick = || {
            let mut last = None;
            while let Ok(Some(h)) = hal.receive() {
                last = Some(h.tick);
            }
            last
        };
        // A SIGSTOP takes effect when the kernel gets to the process, which on this VM was after rt-core had answered
        // more states, now and then; and a SIGCONT discards a stop still pending. So each stop is waited for.
        let stopped = |pid: libc::pid_t| {
            let t0 = Instant::now();
            loop {
                if fbc_process::procinfo::is_stopped(pid) {
                    return;
                }
                assert!(
                    t0.elapsed() < Duration::from_secs(2),
                    "process {pid} did not stop"
                );
                std::thread::sleep(Duration::from_micros(200));
            }
        };
        std::thread::sleep(Duration::from_millis(300));
        latest_telemetry(&tel);
        let pid = trio.procs[2].0.id() as libc::pid_t;
        let stalls = 20;
        // A stall is owed a report when hal-sim published more than rt-core's stale timeout (50 ticks) of states while
        // rt-core was stopped, with a margin for the record read once it is stopped being a tick or two older than the
        // last state it answered. On a loaded host hal-sim (unpinned, SCHED_OTHER here) may itself not run for much of
        // a stop; such a stall owes nothing.
        let owed_above = 60;
        let hal_pid = trio.procs[0].0.id() as libc::pid_t;
        // Stops rt-core for 60 ms (first resuming a stopped hal-sim, if `resume_hal`); returns hal-sim's ticks when
        // rt-core had stopped and when it was let go, if the stall is owed a report.
        let stall = |resume_hal: bool| {
            let pre = newest_hal_tick();
            // SAFETY: signals to the children this test started, which are still running (reaped only by `stop`).
            unsafe { libc::kill(pid, libc::SIGSTOP) };
            stopped(pid);
            let before = newest_hal_tick().or(pre);
            if resume_hal {
                unsafe { libc::kill(hal_pid, libc::SIGCONT) };
            }
            std::thread::sleep(Duration::from_millis(60));
            let during = newest_hal_tick();
            unsafe { libc::kill(pid, libc::SIGCONT) };
            before.zip(during).filter(|&(a, b)| b > a + owed_above)
        };
        let mut owed = 0;
        for _ in 0..stalls {
            owed += stall(false).is_some() as usize;
            std::thread::sleep(Duration::from_millis(100));
            latest_telemetry(&tel);
        }
        // The case a CI run met by chance: hal-sim silent for longer than the stale timeout (rt-core says it is gone),
        // then rt-core stopped while hal-sim runs on. The states it skipped are reported as well as the return.
        // SAFETY: as above.
        unsafe { libc::kill(hal_pid, libc::SIGSTOP) };
        stopped(hal_pid);
        std::thread::sleep(Duration::from_millis(20));
        let both_owed = stall(true);
        std::thread::sleep(Duration::from_millis(200));
        let answered = latest_telemetry(&tel);
        assert!(!answered.is_empty(), "rt-core answers after its stalls");
        let log = trio.log("rt-core");
        let number_after = |line: &str, key: &str| -> Option<u64> {
            let rest = &line[line.find(key)? + key.len()..];
            rest.split(|c: char| !c.is_ascii_digit())
                .next()?
                .parse()
                .ok()
        };
        if let Some((a, b)) = both_owed {
            // The states from the one after the last answered to the one it resumed with (at least `b`). hal-sim
            // sends its status record after the state, so a hal-sim stopped between the two had sent the state of
            // tick a + 1, which rt-core may have answered (a CI run, 2026-12-24: `a` 27466, the report "ticks 27468
            // to 28040").
            let reported = log.lines().any(|line| {
                line.contains("states went by unanswered")
                    && number_after(line, "(ticks ").is_some_and(|from| from <= a + 2)
                    && number_after(line, " to ").is_some_and(|to| to + 1 >= b)
            });
            assert!(
                reported,
                "rt-core stopped after hal-sim's silence (ticks {a} to {b}): its skipped states not reported:\n{log}"
            );
            owed += 1;
        }
        let stalls = stalls + 1;
        assert!(
            owed >= stalls / 2,
            "hal-sim ran on through only {owed} of {stalls} stalls of rt-core: the host starved it, and the test \
         cannot tell what rt-core reports:\n{log}"
        );
        let skipped = log.matches("states went by unanswered").count();
        println!("{skipped} skipped-state reports; {owed} of {stalls} stalls owed one");
        assert!(
            skipped >= owed,
            "{skipped} stalls reported, {owed} owed:\n{log}"
        );
        // A hal-sim that falls silent itself (its own CPU taken for 5 ms) is still reported as lost, and it comes back
        // a tick or two later, as it did not tick meanwhile. A stall of rt-core taken for a lost hal-sim came back some
        // 600 ticks later. If rt-core was stopped while hal-sim was silent, the states it then skipped are reported
        // right before it says the state is back.
        let (mut lost_at, mut skipped_to) = (None, None);
        for line in log.lines() {
            if let Some(k) = number_after(line, "no motor state since tick ") {
                (lost_at, skipped_to) = (Some(k), None);
            } else if line.contains("states went by unanswered") {
                skipped_to = number_after(line, " to ");
            } else if let (Some(k), Some(back)) =
                (lost_at, number_after(line, "motor state back at tick "))
            {
                assert!(
                    back < k + 50 || skipped_to == Some(back - 1),
                    "a stall of rt-core read as a lost hal-sim ({k} → {back}):\n{log}"
                );
                lost_at = None;
            }
        }
        drop((tel, hal, node));
        trio.stop();
    }

    /// Issue 7 item 6: a non-finite motor state entering rt-core. One motor's sensor reads NaN, then +∞ and −∞ on the
    /// speed, for 50 ms each (`hal-sim sensor-fault`). rt-core answers every such state with zero torque and the
    /// safe-output flag, in time, so hal-sim keeps running; it says so in its log; its observers are held, so the
    /// first cycle after the fault starts from the estimates it had before; and nothing else changes.
    #[test]
    fn a_non_finite_motor_state_gets_zero_torque_and_is_reported() {
        use fbc_contract::STATUS_SAFE_OUTPUT;
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let trio = Trio::start("nanstate", &[]);
        let node = trio.instance.node("observer").unwrap();
        let tel = trio.telemetry_sub(&node);
        let before = trio.status();
        std::thread::sleep(Duration::from_millis(200));
        latest_telemetry(&tel);
        for (signal, value) in [("angle", "nan"), ("speed", "inf"), ("speed", "-inf")] {
            let o = bin("hal-sim")
                .args(["--instance", trio.name(), "sensor-fault", "--motor", "7"])
                .args(["--signal", signal, "--value", value, "--for", "0.05"])
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            // Read often enough that the subscriber's buffer (0.1 s) never overflows, until well after the fault.
            let mut records = Vec::new();
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_millis(600) {
                records.extend(latest_telemetry(&tel));
                std::thread::sleep(Duration::from_millis(10));
            }
            let safe: Vec<usize> = (0..records.len())
                .filter(|&i| records[i].status & STATUS_SAFE_OUTPUT != 0)
                .collect();
            let (Some(&first), Some(&last)) = (safe.first(), safe.last()) else {
                panic!(
                    "{signal} = {value}: no safe output in {} records",
                    records.len()
                );
            };
            assert!(
                safe.iter().all(|&i| *records[i].tau == [0.0; MOTORS]),
                "{signal} = {value}: a safe output with torque"
            );
            let span = records[last].tick - records[first].tick + 1;
            assert!(
                span <= 500,
                "{signal} = {value}: safe outputs over {span} ticks, the fault lasts 500"
            );
            assert!(
                first > 0 && last + 1 < records.len(),
                "the fault is inside the window"
            );
            let (pre, post) = (&records[first - 1], &records[last + 1]);
            assert_eq!(post.status & STATUS_SAFE_OUTPUT, 0);
            assert!(post.tau.iter().all(|t| t.is_finite()));
            assert_eq!(
                post.tau_dis, pre.tau_dis,
                "{signal} = {value}: the observers are not held across the fault"
            );
            let jump = pre
                .tau
                .iter()
                .zip(&post.tau)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            println!(
                "{signal} = {value}: {} safe outputs over {span} ticks; torque before → after the fault differs by at \
             most {jump:.3e} N·m (the robot ran 50 ms unpowered in between)",
                safe.len()
            );
        }
        let log = trio.log("rt-core");
        assert!(
            log.contains("cycles with a non-finite motor state"),
            "{log}"
        );
        let after = trio.status();
        assert_eq!(after["hal_sim"]["mode"], "running");
        assert_eq!(after["hal_sim"]["safe_stops"], 0);
        assert_eq!(after["step"], before["step"]);
        assert_eq!(after["plan"]["rank"], 18);
        // a motor that does not exist, and a value that is not a number, are refused
        for (args, says) in [
            (
                &["--motor", "18", "--value", "nan"][..],
                "motor 18: the robot has 18 motors",
            ),
            (
                &["--motor", "3", "--value", "lots"][..],
                "invalid value 'lots'",
            ),
        ] {
            let o = bin("hal-sim")
                .args(["--instance", trio.name(), "sensor-fault"])
                .args(args)
                .output()
                .unwrap();
            assert_eq!(o.status.code(), Some(2), "{args:?}");
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(err.lines().next().unwrap_or("").contains(says), "{err}");
            assert!(!err.contains("panicked"), "{err}");
        }
        drop((tel, node));
        trio.stop();
    }

    /// Issue 7 item 2: rt-core killed with SIGKILL mid-run. hal-sim counts the misses and goes to its safe stop after
    /// exactly `--max-misses` of them; a restarted rt-core answers at once, with observers primed from the measured
    /// state (and kept primed while the drives are off, so they do not wind up); hal-sim stays stopped until told, and
    /// the torque the drives apply at the resume does not jump.
    #[test]
    fn a_killed_rt_core_stops_the_drives_and_a_new_one_resumes_when_told() {
        use fbc_contract::{HAL_RUNNING, HAL_SAFE_STOP, HalStatus};
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        // 100 misses (10 ms) rather than the default 20: a host stall on the shared VM must not stop the drives
        // before the kill does
        let max_misses = 100u64;
        let watch = StealWatch::start();
        let mut trio = Trio::start("rtkill", &["--max-misses", "100"]);
        let node = trio.instance.node("observer").unwrap();
        let hal_sub = trio.hal_status_sub(&node);
        let tel = trio.telemetry_sub(&node);
        let drain_hal = || {
            let mut out: Vec<HalStatus<MOTORS>> = Vec::new();
            while let Ok(Some(h)) = hal_sub.receive() {
                out.push(*h);
            }
            out
        };
        std::thread::sleep(Duration::from_millis(300));
        drain_hal();
        latest_telemetry(&tel);
        let before = trio.status();
        // what the host took up to now: a safe stop before the kill is the host's if it took longer than the contract
        let stolen = watch.finish();
        if before["hal_sim"]["safe_stops"] != 0 {
            if stolen >= 10.0 {
                skipped(&format!(
                    "a_killed_rt_core_…: the drives stopped before the kill while the host took {stolen:.0} ms from \
                     one vCPU within 250 ms (steal time in /proc/stat), longer than the test's 10-ms contract"
                ));
                return;
            }
            panic!(
                "a safe stop before the kill, the host having taken at most {stolen:.0} ms: {before}"
            );
        }

        let rt = &mut trio.procs[2].0;
        let _ = rt.kill();
        let _ = rt.wait();
        let mut seen = Vec::new();
        let t0 = Instant::now();
        let stop = loop {
            seen.extend(drain_hal());
            if let Some(h) = seen.iter().find(|h| h.mode == HAL_SAFE_STOP) {
                break *h;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "no safe stop; {}",
                trio.log("hal-sim")
            );
            std::thread::sleep(Duration::from_millis(2));
        };
        // the last command answered tick `command_tick`; every tick after it was a miss
        let missed = stop.tick - stop.command_tick;
        eprintln!(
            "safe stop at tick {} after {missed} missed ticks",
            stop.tick
        );
        assert_eq!(stop.consecutive_misses, max_misses);
        assert!(missed <= max_misses + 1, "{missed} ticks");
        let t1 = Instant::now();
        while !trio.log("hal-sim").contains("SAFE STOP") && t1.elapsed() < Duration::from_secs(3) {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(
            trio.log("hal-sim").contains("SAFE STOP"),
            "{}",
            trio.log("hal-sim")
        );
        let damping: f64 = stop.tau_applied.iter().map(|t| t.abs()).fold(0.0, f64::max);

        // a new rt-core: it answers, the drives stay off
        std::thread::sleep(Duration::from_millis(200));
        let log = trio.dir.join("rt-core-2.log");
        trio.procs[2] = Proc::start(
            "rt-core",
            &[
                "--instance",
                trio.name(),
                "--allow-degraded",
                "--stats-every",
                "0",
            ],
            &log,
        );
        let t0 = Instant::now();
        let mut first = Vec::new();
        while first.len() < 100 {
            first.extend(latest_telemetry(&tel));
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "the new rt-core did not answer: {}\n{}",
                std::fs::read_to_string(&log).unwrap_or_default(),
                trio.status()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        std::thread::sleep(Duration::from_millis(300));
        let answered = latest_telemetry(&tel);
        let held = drain_hal();
        assert!(
            held.iter().all(|h| h.mode == HAL_SAFE_STOP),
            "hal-sim resumes only when told"
        );
        let tau_max = 0.1;
        let commanded: f64 = answered
            .iter()
            .flat_map(|t| t.tau.iter())
            .map(|t| t.abs())
            .fold(0.0, f64::max);
        let estimated: f64 = answered
            .iter()
            .flat_map(|t| t.tau_dis.iter())
            .map(|t| t.abs())
            .fold(0.0, f64::max);
        eprintln!(
            "while stopped: applied damping up to {damping:.2e} N·m, commands up to {commanded:.2e} N·m, disturbance estimates up to {estimated:.2e} N·m (τ_max {tau_max})"
        );
        // Measured: estimates 0 and commands 1.2e-4 N·m. Without the re-priming the DOB wound up to 0.09999 N·m.
        assert!(
            estimated < 0.1 * tau_max,
            "the observers wound up while the drives were off: {estimated} N·m"
        );
        assert!(
            commanded < 0.1 * tau_max,
            "the references follow the stopped robot: commands up to {commanded} N·m"
        );

        let o = bin("hal-sim")
            .args(["--instance", trio.name(), "resume"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let mut after: Vec<HalStatus<MOTORS>> = held;
        let t0 = Instant::now();
        let k = loop {
            after.extend(drain_hal());
            if let Some(k) = after.iter().position(|h| h.mode == HAL_RUNNING)
                && after.len() > k + 50
            {
                break k;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "not resumed; {}",
                trio.log("hal-sim")
            );
            std::thread::sleep(Duration::from_millis(2));
        };
        let step = |w: &[HalStatus<MOTORS>]| {
            w[0].tau_applied
                .iter()
                .zip(&w[1].tau_applied)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f64, f64::max)
        };
        let at_resume = after[k.saturating_sub(2)..k + 50]
            .windows(2)
            .map(step)
            .fold(0.0f64, f64::max);
        eprintln!("largest applied-torque step across the resume: {at_resume:.2e} N·m");
        // The bound: 1e-2 N·m (10 % of τ_max) between two ticks across the resume. Measured 3.9e-3 to 4.2e-3 over 6
        // runs: the sum motors' VC speeds returning from standstill over resume_ramp_s (0.5 s). Before the supervisor
        // held its references during the safe stop, the VC spun the motors up at the torque limit: 0.104.
        assert!(
            at_resume < 1e-2,
            "torque jump {at_resume} N·m at the resume"
        );
        let status = trio.status();
        assert_eq!(status["hal_sim"]["safe_stops"], 1);
        drop((tel, hal_sub, node));
        trio.stop();
    }

    /// Issue 7 item 8: who may touch the robot. Every file of a running instance — shared memory in `/dev/shm`, node,
    /// service and event files under iceoryx2's root — is the owner's alone (no group or other bits), and a client
    /// run as another, unprivileged user (`nobody`) can neither read the motor state nor send a step change, a push or
    /// a plan (a supervisor daemon of its own): each attempt ends with one line saying why and a non-zero exit, and
    /// the running system is unchanged.
    ///
    /// It needs root (to run the clients as `nobody` with setpriv), so it is ignored unless asked for: `.ci/run`
    /// runs the wall-clock group as root with `--include-ignored`. Asked for without root, it fails and says why.
    #[test]
    #[ignore = "needs root (runs clients as the user nobody); .ci/run runs it with --include-ignored"]
    fn another_user_can_neither_read_the_state_nor_command_the_robot() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        // SAFETY: geteuid has no preconditions.
        assert_eq!(
            unsafe { libc::geteuid() },
            0,
            "this test runs clients as another user (setpriv) and needs root"
        );
        let trio = Trio::start("perms", &[]);
        let files = trio.instance.leftover_files();
        assert!(files.len() > 5, "the instance's files: {files:?}");
        for f in &files {
            use std::os::unix::fs::PermissionsExt;
            // (a file may go between the listing and here: a CLI's node, say, as it closes)
            let Ok(meta) = std::fs::metadata(f) else {
                continue;
            };
            let mode = meta.permissions().mode();
            assert_eq!(
                mode & 0o077,
                0,
                "{} is mode {:o}",
                f.display(),
                mode & 0o777
            );
        }
        let as_nobody = |program: &str, args: &[&str]| {
            let exe = bin_dir().join(program);
            // (`timeout`: a client that got in would not stop by itself)
            Command::new("timeout")
                .args([
                    "10",
                    "setpriv",
                    "--reuid=nobody",
                    "--regid=nogroup",
                    "--clear-groups",
                    "--",
                ])
                .arg(exe)
                .args(args)
                .env("HOME", "/nonexistent")
                .output()
                .unwrap()
        };
        let name = trio.name().to_string();
        let attempts: [(&str, Vec<&str>); 6] = [
            ("supervisor", vec!["--instance", &name, "status"]),
            // a second supervisor daemon would publish plans
            ("supervisor", vec!["--instance", &name, "run"]),
            ("supervisor", vec!["--instance", &name, "step", "2"]),
            ("supervisor", vec!["--instance", &name, "shutdown"]),
            (
                "hal-sim",
                vec!["--instance", &name, "push", "--arm", "A", "--force", "5"],
            ),
            (
                "rt-jitter",
                vec!["attach", "--instance", &name, "--duration", "0.2"],
            ),
        ];
        for (program, args) in &attempts {
            let o = as_nobody(program, args);
            let err = String::from_utf8_lossy(&o.stderr);
            eprintln!("as nobody: {program} {}: {}", args.join(" "), err.trim());
            assert!(
                !o.status.success(),
                "{program} {args:?} succeeded as nobody"
            );
            assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
            assert!(err.contains("permission denied"), "says why: {err}");
            assert!(
                o.stdout.is_empty(),
                "nothing read: {}",
                String::from_utf8_lossy(&o.stdout)
            );
        }
        // the shared memory itself: not even readable
        let shm: Vec<&PathBuf> = files.iter().filter(|f| f.starts_with("/dev/shm")).collect();
        assert!(!shm.is_empty());
        for f in shm {
            let o = Command::new("setpriv")
                .args([
                    "--reuid=nobody",
                    "--regid=nogroup",
                    "--clear-groups",
                    "--",
                    "cat",
                ])
                .arg(f)
                .output()
                .unwrap();
            assert!(
                !o.status.success() && o.stdout.is_empty(),
                "{} readable by nobody",
                f.display()
            );
        }
        let status = trio.status();
        assert_eq!(status["step"], 1, "no step change reached the supervisor");
        assert_eq!(status["hal_sim"]["safe_stops"], 0);
        trio.stop();
    }

    /// Issue 7 item 7, the short soak: 60 s of `rt-jitter soak` (Steps 1 → 4 in a loop, a push in each Step 2) with
    /// no safe stop, no step change refused, no plan refused, no heap allocation in the loop, and hal-sim's and
    /// rt-core's memory constant (locked and prefaulted). The long soak is the same command with `--duration 1800`.
    #[test]
    fn a_short_soak_passes() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let dir = scratch("soak");
        let json = dir.join("soak.json");
        let watch = StealWatch::start();
        let o = Command::new(env!("CARGO_BIN_EXE_rt-jitter"))
            .args([
                "soak",
                "--duration",
                "60",
                "--step-every",
                "1",
                "--max-misses",
                "1000",
            ])
            .arg("--bin-dir")
            .arg(bin_dir())
            .arg("--json")
            .arg(&json)
            .output()
            .unwrap();
        let stolen = watch.finish();
        let stdout = String::from_utf8_lossy(&o.stdout);
        // the soak's contract is --max-misses 1000: 100 ms at 10 kHz
        let stopped = std::fs::read_to_string(&json)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|r| r["system"]["safe_stops"].as_u64())
            .is_some_and(|n| n > 0);
        if !o.status.success() && stopped && stolen >= 100.0 {
            skipped(&format!(
                "a_short_soak_passes: the soak went to a safe stop and the host took {stolen:.0} ms from one vCPU \
                 within 250 ms (steal time in /proc/stat), longer than the soak's 100-ms contract"
            ));
            eprintln!("{stdout}");
            return;
        }
        assert!(
            o.status.success(),
            "most stolen by the host: {stolen:.0} ms\n{stdout}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        eprintln!("{stdout}");
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let (sys, soak) = (&r["system"], &r["soak"]);
        assert_eq!(r["verdict"]["pass"], true, "{}", r["verdict"]);
        assert!(stdout.contains("soak: PASS"), "{stdout}");
        assert_eq!(sys["safe_stops"], 0, "{sys}");
        assert!(soak["steps"].as_u64().unwrap() >= 50, "{soak}");
        assert_eq!(soak["steps_refused"], 0, "{soak}");
        assert_eq!(soak["task_errors"].as_array().unwrap().len(), 0, "{soak}");
        assert_eq!(soak["plans_refused_by_rt_core"], 0, "{soak}");
        assert_eq!(soak["rt_core_heap_allocs"], 0, "{soak}");
        let memory = soak["resident_memory"].as_object().unwrap();
        for process in ["hal-sim", "rt-core"] {
            let growth = memory[process]["growth_bytes"].as_i64().unwrap();
            assert!(
                growth.abs() <= 64 * 1024,
                "{process} grew by {growth} bytes"
            );
        }
        let growth = memory["supervisor"]["growth_bytes"].as_i64().unwrap();
        assert!(growth <= 4 << 20, "supervisor grew by {growth} bytes");
    }

    /// Issue 26 item 4: the identification on the real processes in real time (`rt-launch identify --mode
    /// realtime`), with whatever deadline misses the host gives. The cycle after each late command is flagged and the
    /// fit restarts there; the accuracy required is the in-process one (docs/calibration.md). A safe stop while the
    /// host took a vCPU for at least the 20-ms contract says SKIPPED.
    #[test]
    fn identification_in_real_time_meets_the_accuracy_despite_deadline_misses() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let _ = bin_dir();
        let dir = scratch("identify");
        let out = dir.join("id");
        let watch = StealWatch::start();
        let o = Command::new(env!("CARGO_BIN_EXE_rt-launch"))
            .args([
                "identify",
                "--mode",
                "realtime",
                "--plant",
                concat!(env!("CARGO_MANIFEST_DIR"), "/../plants/mismatch-30.toml"),
                "--out",
            ])
            .arg(&out)
            .output()
            .unwrap();
        let stolen = watch.finish();
        let stdout = String::from_utf8_lossy(&o.stdout);
        let stderr = String::from_utf8_lossy(&o.stderr);
        if o.status.code() == Some(3) && stolen >= 20.0 {
            skipped(&format!(
                "identification_in_real_time_…: the drives went to their safe stop and the host took {stolen:.0} ms \
                 from one vCPU within 250 ms (steal time in /proc/stat), longer than the 20-ms contract"
            ));
            eprintln!("{stdout}\n{stderr}");
            return;
        }
        assert!(
            o.status.success(),
            "most stolen by the host: {stolen:.0} ms\n{stdout}\n{stderr}"
        );
        eprintln!("{stdout}");
        assert!(stdout.contains("real time: "), "{stdout}");
        let report: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("identification.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(report["mode"], "realtime");
        let worst = check_accuracy(&report, &Truth::mismatch_30(), "real time");
        eprintln!(
            "worst relative errors: J {:.2e}, F_c {:.2e}, B {:.2e}",
            worst[0], worst[1], worst[2]
        );
    }

    /// The bilateral system (two arms from URDF, 6 motors) on the real processes in real time: the same claims as
    /// in process (docs/robots.md), the bilateral figure, and the slave's wall in the recording.
    #[test]
    fn the_bilateral_system_meets_its_claims_in_real_time() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let _ = bin_dir();
        let dir = scratch("bilateral");
        let out = dir.join("run");
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
        let watch = StealWatch::start();
        let o = Command::new(env!("CARGO_BIN_EXE_rt-launch"))
            .args(["--check", "--role"])
            .arg(format!("{root}/roles/bilateral.toml"))
            .arg("--plant")
            .arg(format!("{root}/plants/bilateral.toml"))
            .arg("--scenario")
            .arg(format!("{root}/scenarios/bilateral.toml"))
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let stolen = watch.finish();
        let stdout = String::from_utf8_lossy(&o.stdout);
        let stderr = String::from_utf8_lossy(&o.stderr);
        if o.status.code() == Some(3) && stolen >= 20.0 {
            skipped(&format!(
                "the_bilateral_system_…: the drives went to their safe stop and the host took {stolen:.0} ms from \
                 one vCPU within 250 ms (steal time in /proc/stat), longer than the 20-ms contract"
            ));
            eprintln!("{stdout}\n{stderr}");
            return;
        }
        assert!(
            o.status.success(),
            "most stolen by the host: {stolen:.0} ms\n{stdout}\n{stderr}"
        );
        eprintln!("{stdout}");
        let s = summary(&out);
        assert_eq!(s["mode"], "realtime");
        assert_eq!(s["rank_min"], 6);
        let claims = s["claims"].as_array().unwrap();
        assert_eq!(claims.len(), 4, "{claims:?}");
        assert!(claims.iter().all(|c| c["pass"] == true), "{claims:?}");
        assert!(out.join("fig_bilateral.png").is_file());
        let csv = std::fs::read_to_string(out.join("telemetry.csv")).unwrap();
        assert!(csv.lines().next().unwrap().contains("contact_S_x_n"));
    }

    /// `rt-launch --interactive` leaves the system running for the CLIs; Ctrl-C (SIGINT to the launcher) stops every
    /// process in order and leaves nothing of the instance in shared memory.
    #[test]
    fn interactive_launch_stops_cleanly_on_ctrl_c() {
        let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let dir = scratch("interactive");
        let name = instance_name("interactive");
        let mut launcher = Proc(
            Command::new(env!("CARGO_BIN_EXE_rt-launch"))
                .args(["--interactive", "--instance", &name, "--out"])
                .arg(&dir)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap(),
        );
        let instance = Instance::new(&name).unwrap();
        let t0 = Instant::now();
        loop {
            let o = bin("supervisor")
                .args(["--instance", &name, "status", "--json"])
                .output()
                .unwrap();
            if o.status.success() {
                let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
                if v["rt_core"]["tick"].as_u64().unwrap_or(0) > 100 {
                    break;
                }
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "the interactive system did not start"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        let o = bin("supervisor")
            .args(["--instance", &name, "step", "2"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        // SAFETY: SIGINT to our own child, as a terminal's Ctrl-C would send it.
        unsafe { libc::kill(launcher.0.id() as libc::pid_t, libc::SIGINT) };
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = launcher.0.try_wait().unwrap() {
                break s;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(15),
                "rt-launch did not stop on SIGINT"
            );
            std::thread::sleep(Duration::from_millis(20));
        };
        let mut err = String::new();
        use std::io::Read;
        launcher
            .0
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut err)
            .unwrap();
        assert!(status.success(), "{err}");
        assert!(err.contains("stopped"), "{err}");
        assert_eq!(
            instance.live_nodes(),
            Vec::<String>::new(),
            "no process of the instance is left"
        );
        assert_eq!(instance.leftover_files(), Vec::<PathBuf>::new());
    }
}
