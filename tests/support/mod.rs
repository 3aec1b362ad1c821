//! Shared test machinery: launching stacks, unique domains, waiting on
//! conditions with deadlines (never sleeping for a fixed time).

pub mod machine;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use interfaces::runtime::{Domain, Mode, RealtimeSettings, Runtime, RuntimeConfig};

/// The `echelon` binary under test.
pub fn echelon() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_echelon"))
}

/// The repository root.
pub fn repo() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    root.canonicalize().unwrap_or(root)
}

pub fn fixture(rel: &str) -> PathBuf {
    repo().join("tests/fixtures").join(rel)
}

/// A domain no other test (or stack) uses; its shared memory is removed when
/// the guard drops (declare it first in a test, so it drops last). It holds
/// the test's turn on the machine (see [`machine`]).
pub fn unique_domain(tag: &str) -> TestDomain {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let turn = machine::share();
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    TestDomain {
        domain: Domain::new(&format!("t{}-{tag}-{n}", std::process::id())).unwrap(),
        _turn: turn,
    }
}

pub struct TestDomain {
    domain: Domain,
    /// Released after the domain's resources are removed.
    _turn: Option<machine::Shared>,
}

impl std::ops::Deref for TestDomain {
    type Target = Domain;
    fn deref(&self) -> &Domain {
        &self.domain
    }
}

impl Drop for TestDomain {
    fn drop(&mut self) {
        let _ = self.domain.remove_resources();
    }
}

/// A runtime for the test process itself, joined to `domain`.
pub fn test_runtime(domain: &Domain, name: &str) -> Runtime {
    Runtime::start(RuntimeConfig {
        name: name.to_owned(),
        domain: domain.clone(),
        mode: Mode::Realtime,
        realtime: RealtimeSettings::default(),
    })
    .unwrap()
}

pub use interfaces::testing::wait_until;

/// A launched stack; stopped (SIGINT, then SIGKILL) when dropped.
pub struct LaunchedStack {
    pub child: Child,
    stderr: mpsc::Receiver<String>,
    pub log: Vec<String>,
}

impl LaunchedStack {
    /// `echelon launch MANIFEST --domain <domain> ARGS…`.
    pub fn launch(manifest: &Path, domain: &Domain, args: &[&str]) -> LaunchedStack {
        let mut command = Command::new(echelon());
        command
            .arg("launch")
            .arg(manifest)
            .arg("--domain")
            .arg(domain.name())
            .args(args);
        Self::spawn(command)
    }

    pub fn spawn(mut command: Command) -> LaunchedStack {
        let mut child = command
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (tx, stderr) = mpsc::channel();
        let pipe = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        LaunchedStack {
            child,
            stderr,
            log: Vec::new(),
        }
    }

    /// Collects the launcher's log lines that arrived so far.
    pub fn drain_log(&mut self) -> &[String] {
        while let Ok(line) = self.stderr.try_recv() {
            self.log.push(line);
        }
        &self.log
    }

    /// Waits for the launcher to exit, up to `timeout`.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let mut status = None;
        wait_until(timeout, || {
            status = self.child.try_wait().unwrap();
            status.is_some()
        });
        self.drain_log();
        status
    }

    pub fn interrupt(&self) {
        unsafe { libc::kill(self.child.id() as i32, libc::SIGINT) };
    }
}

impl Drop for LaunchedStack {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.interrupt();
            if self.wait_exit(Duration::from_secs(10)).is_none() {
                let _ = self.child.kill();
                let _ = self.child.wait();
            }
        }
    }
}

/// True while a process with this pid exists (and is not a zombie of ours).
pub fn pid_alive(pid: u32) -> bool {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    !status.is_empty()
        && !status
            .lines()
            .any(|l| l.starts_with("State:") && l.contains('Z'))
}

/// Writes `text` to a fresh manifest file for one test and returns its path.
pub fn write_manifest(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("echelon-tests-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

/// A loopback TCP port free right now (bound and released), for a test's
/// own network endpoints: fixed ports would collide between tests running at
/// once.
pub fn free_loopback_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Waits until the stack in `domain` has run `until_ns` of stack time (its
/// `sim/clock`), or its launcher has exited; the newest stack time seen.
pub fn wait_for_stack_time(
    stack: &mut LaunchedStack,
    domain: &Domain,
    until_ns: u64,
    timeout: Duration,
) -> u64 {
    let rt = test_runtime(domain, "stack-time-watcher");
    let clock = rt
        .subscribe(&interfaces::topic::names::CLOCK.name())
        .unwrap();
    let mut newest = 0;
    wait_until(timeout, || {
        let _ = clock.wait_for_wakeup(Duration::from_millis(20));
        if let Some(tick) = clock.latest().unwrap() {
            newest = newest.max(tick.header.stamp_ns);
        }
        newest >= until_ns || stack.child.try_wait().unwrap().is_some()
    });
    newest
}

/// The pid of `process`, from the launcher's `PROCESS ready (pid N)` line.
pub fn pid_of(stack: &mut LaunchedStack, process: &str) -> i32 {
    let marker = format!("{process} ready (pid ");
    stack
        .drain_log()
        .iter()
        .find_map(|line| {
            let (_, rest) = line.split_once(&marker)?;
            rest.split(')').next()?.parse().ok()
        })
        .unwrap_or_else(|| panic!("no `{marker}N)` line: {:#?}", stack.log))
}

/// The safety every scenario's report must show, robot by robot: no collision,
/// more than `obstacle_m` from every obstacle and `robot_m` from every other
/// robot, and within the P3-AT's speed limits (robots/p3at.urdf). `what` names
/// the run in the failure messages.
pub fn assert_safe_run(
    report: &echelon::report::Report,
    what: &str,
    obstacle_m: f64,
    robot_m: f64,
) {
    let limits = (1.2 + 1e-9, 5.236 + 1e-6); // the P3-AT's, robots/p3at.urdf
    for (name, r) in &report.robots {
        assert_eq!(r.collisions, 0, "{what}: {name} collided");
        let obstacle = r.min_obstacle_distance_m.unwrap();
        let robot = r.min_robot_distance_m.unwrap();
        assert!(
            obstacle > obstacle_m,
            "{what}: {name} came {obstacle:.3} m from an obstacle"
        );
        assert!(
            robot > robot_m,
            "{what}: {name} came {robot:.3} m from a robot"
        );
        assert!(
            r.max_abs_v.unwrap() <= limits.0,
            "{what}: {name} |v| {:?}",
            r.max_abs_v
        );
        assert!(
            r.max_abs_omega.unwrap() <= limits.1,
            "{what}: {name} |ω| {:?}",
            r.max_abs_omega
        );
    }
}

/// Runs the shipped `manifest` (from the repository root) with `sets`
/// (`--set` arguments; 20 s of stack time unless they say otherwise),
/// recorded; returns the recording.
pub fn run_lockstep(manifest: &str, tag: &str, sets: &[String]) -> echelon::report::Recording {
    let dir = std::env::temp_dir().join(format!("echelon-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("run.mcap");
    let record = path.display().to_string();
    let duration = "duration_s=20".to_owned();
    let mut args = vec!["--record", record.as_str(), "--set", duration.as_str()];
    for set in sets {
        args.extend(["--set", set.as_str()]);
    }
    let domain = unique_domain(tag);
    let mut stack = LaunchedStack::launch(&repo().join(manifest), &domain, &args);
    let status = stack
        .wait_exit(Duration::from_secs(600))
        .expect("the run did not end");
    assert!(status.success(), "{manifest} failed: {:#?}", stack.log);
    let recording = echelon::report::read(&path).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    recording
}
