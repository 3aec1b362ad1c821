//! `echelon check` (and `launch` before it starts anything) refuses what cannot run
//! (issue 18): files that are not files, stacks that can never end, limits that
//! would only fail at start-up, too little shared memory, and says where, once.
//! And the one fault it cannot refuse, a simulator that dies, ends the stack.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

use crate::support::{self, LaunchedStack, pid_alive, unique_domain, wait_until};

/// A failure bound only: every `check` here answers in well under a second.
const CHECK_TIMEOUT: Duration = Duration::from_secs(60);
const RUN_TIMEOUT: Duration = Duration::from_secs(300);

/// A fresh, empty directory for one test's files.
fn scratch(tag: &str) -> PathBuf {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("echelon-check-{}-{tag}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn mkfifo(path: &Path) {
    let c_path = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()).unwrap();
    assert_eq!(unsafe { libc::mkfifo(c_path.as_ptr(), 0o600) }, 0);
}

/// Runs `echelon ARGS` with `env`, its stdin an open pipe nobody writes to (so a
/// command that reads stdin blocks), and kills it if it has not exited by the
/// deadline: a hang is a failure, not a stuck test.
fn echelon_with(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut child = Command::new(support::echelon())
        .args(args)
        .envs(env.iter().copied())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let _stdin = child.stdin.take();
    let mut stdout = child.stdout.take().unwrap();
    let mut stderr = child.stderr.take().unwrap();
    let out = std::thread::spawn(move || {
        let mut text = Vec::new();
        let _ = stdout.read_to_end(&mut text);
        text
    });
    let err = std::thread::spawn(move || {
        let mut text = Vec::new();
        // Bounded: a command that echoes a megabyte must still be read.
        let _ = (&mut stderr).take(64 << 20).read_to_end(&mut text);
        text
    });
    let mut status = None;
    let exited = wait_until(CHECK_TIMEOUT, || {
        status = child.try_wait().unwrap();
        status.is_some()
    });
    if !exited {
        let _ = child.kill();
        let _ = child.wait();
        panic!(
            "`echelon {}` did not exit within {CHECK_TIMEOUT:?}",
            args.join(" ")
        );
    }
    Output {
        status: status.unwrap(),
        stdout: out.join().unwrap(),
        stderr: err.join().unwrap(),
    }
}

fn echelon(args: &[&str]) -> Output {
    echelon_with(args, &[])
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// `check MANIFEST ARGS…` must refuse with exit code 2; its stderr.
fn refused(manifest: &Path, args: &[&str]) -> String {
    let mut all = vec!["check", manifest.to_str().unwrap()];
    all.extend_from_slice(args);
    let output = echelon(&all);
    let text = stderr(&output);
    assert_eq!(
        output.status.code(),
        Some(2),
        "`echelon {}` was not refused:\n{text}",
        all.join(" ")
    );
    text
}

/// A small valid manifest: one robot of the repository's URDF, a ticker.
fn minimal(extra: &str) -> String {
    let urdf = support::repo().join("robots/p3at.urdf");
    format!(
        "name = \"small\"\n{extra}\n[robots.r0]\nurdf = \"{}\"\n[process.ticker]\nkind = \"ticker\"\nparams = {{ rate_hz = 10.0 }}\n",
        urdf.display()
    )
}

// --- Item 7: files named by the user -------------------------------------------

#[test]
fn includes_worlds_and_urdfs_must_be_regular_files() {
    let dir = scratch("special");
    let fifo = dir.join("fifo");
    mkfifo(&fifo);
    let subdir = dir.join("a-directory");
    std::fs::create_dir_all(&subdir).unwrap();
    let fifo = fifo.display().to_string();
    let subdir = subdir.display().to_string();
    let cases: Vec<(String, &str, &str)> = vec![
        (
            format!("include = \"/dev/zero\"\n{}", minimal("")),
            "/dev/zero",
            "a character device",
        ),
        (
            format!("include = \"/dev/urandom\"\n{}", minimal("")),
            "/dev/urandom",
            "a character device",
        ),
        (
            format!("include = \"{fifo}\"\n{}", minimal("")),
            &fifo,
            "a FIFO",
        ),
        (
            format!("include = \"{subdir}\"\n{}", minimal("")),
            &subdir,
            "a directory",
        ),
        // stdin is a pipe here (one that nobody writes to).
        (
            format!("include = \"/dev/stdin\"\n{}", minimal("")),
            "/dev/stdin",
            "a FIFO",
        ),
        (
            format!("world = \"/dev/zero\"\n{}", minimal("")),
            "/dev/zero",
            "a character device",
        ),
        (
            format!("world = \"{fifo}\"\n{}", minimal("")),
            &fifo,
            "a FIFO",
        ),
        (
            format!("world = \"{subdir}\"\n{}", minimal("")),
            &subdir,
            "a directory",
        ),
        (
            minimal("").replace(
                &support::repo()
                    .join("robots/p3at.urdf")
                    .display()
                    .to_string(),
                &fifo,
            ),
            &fifo,
            "a FIFO",
        ),
    ];
    for (i, (text, path, what)) in cases.iter().enumerate() {
        let manifest = dir.join(format!("m{i}.toml"));
        std::fs::write(&manifest, text).unwrap();
        let message = refused(&manifest, &[]);
        assert!(
            message.contains(path) && message.contains(what),
            "case {i} ({path}): want \"{what}\" in:\n{message}"
        );
        assert!(!message.contains("not found"), "case {i}: {message}");
        assert!(
            message.contains(&format!("m{i}.toml:")),
            "case {i}: no file:line: {message}"
        );
    }
}

#[test]
fn files_above_the_size_cap_are_refused_unread() {
    let dir = scratch("large");
    // Sparse: 17 MiB that take no disk.
    let big = dir.join("big.toml");
    std::fs::File::create(&big)
        .unwrap()
        .set_len(17 << 20)
        .unwrap();
    for key in ["include", "world"] {
        let manifest = dir.join(format!("{key}.toml"));
        std::fs::write(
            &manifest,
            format!("{key} = \"{}\"\n{}", big.display(), minimal("")),
        )
        .unwrap();
        let message = refused(&manifest, &[]);
        assert!(
            message.contains(&format!("{} bytes", 17u64 << 20)) && message.contains("16777216"),
            "{key}: {message}"
        );
    }
    let message = refused(&big, &[]);
    assert!(message.contains("cannot read the manifest"), "{message}");
}

// --- Item 11: messages ----------------------------------------------------------

#[test]
fn invalid_utf8_is_reported_at_its_line() {
    let dir = scratch("utf8");
    let manifest = dir.join("bad.toml");
    let text = minimal("");
    // Spoil the robot's `urdf = "…"`, a few lines down.
    let at = text.find("urdf = \"").unwrap() + "urdf = \"".len();
    let line3 = line_of(&text, "urdf = ");
    assert!(line3 > 1);
    let mut bytes = text.into_bytes();
    bytes.insert(at, 0xff);
    std::fs::write(&manifest, &bytes).unwrap();
    let message = refused(&manifest, &[]);
    assert!(
        message.contains(&format!("bad.toml:{line3}: ")) && message.contains("UTF-8"),
        "{message}"
    );
    // In an included file: its own line, and where it was included from.
    let root = dir.join("root.toml");
    std::fs::write(&root, "name = \"x\"\ninclude = \"bad.toml\"\n").unwrap();
    let message = refused(&root, &[]);
    assert!(
        message.contains(&format!("bad.toml:{line3}: "))
            && message.contains("included from")
            && message.contains("root.toml:2"),
        "{message}"
    );
}

/// The line of `needle` in `text`, 1-based.
fn line_of(text: &str, needle: &str) -> usize {
    let at = text
        .find(needle)
        .unwrap_or_else(|| panic!("{needle:?} not in the manifest"));
    text[..at].matches('\n').count() + 1
}

#[test]
fn whole_stack_checks_give_the_line_of_the_table_at_fault() {
    let dir = scratch("lines");
    let repo = support::repo();
    let urdf = repo.join("robots/p3at.urdf").display().to_string();
    let sim = "[process.sim]\nkind = \"sim\"\nends_stack = true\n";
    let cases: Vec<(&str, String, &str, &str)> = vec![
        (
            "overlapping starts",
            format!(
                "name = \"o\"\nmode = \"lockstep\"\n[robots.a]\nurdf = \"{urdf}\"\n[robots.b]\nurdf = \"{urdf}\"\nstart = {{ x_m = 0.1 }}\n{sim}"
            ),
            "start = { x_m = 0.1 }",
            "robots.b.start",
        ),
        (
            "a process without a robot",
            format!(
                "name = \"n\"\n[robots.a]\nurdf = \"{urdf}\"\n[process.rec]\nkind = \"reconstructor\"\n"
            ),
            "[process.rec]",
            "process.rec",
        ),
        (
            "an unknown robot in the simulator's params",
            format!(
                "name = \"u\"\nmode = \"lockstep\"\n[robots.a]\nurdf = \"{urdf}\"\n{sim}[process.sim.params]\ncamera_outages = [{{ robot = \"zz\", from_s = 1.0, to_s = 2.0 }}]\n"
            ),
            "[process.sim.params]",
            "process.sim.params",
        ),
        (
            "differing [virtual_structure] tables",
            {
                let text = std::fs::read_to_string(repo.join("launch/sim/virtual_structure.toml"))
                    .unwrap()
                    .replace("../../robots/", &format!("{}/robots/", repo.display()))
                    .replace("../worlds/", &format!("{}/launch/worlds/", repo.display()));
                format!("{text}\n[process.r2-controller.params.virtual_structure]\nr_n_m = 0.7\n")
            },
            "[process.r2-controller.params.virtual_structure]\nr_n_m = 0.7",
            "virtual_structure",
        ),
    ];
    for (what, text, table, key) in cases {
        let manifest = dir.join("m.toml");
        std::fs::write(&manifest, &text).unwrap();
        let message = refused(&manifest, &[]);
        // The first line of the table at fault; for a merged one, the first
        // line it appears on.
        let line = line_of(&text, table.lines().next().unwrap());
        let first_line = message.lines().next().unwrap_or_default();
        assert!(
            first_line.contains(&format!("m.toml:{line}: ")) || {
                let first = line_of(&text, &format!("[{key}"));
                key == "virtual_structure" && first_line.contains(&format!("m.toml:{first}: "))
            },
            "{what}: want line {line} in:\n{message}"
        );
        assert!(
            first_line.contains(key),
            "{what}: want key {key} in:\n{message}"
        );
    }
}

// --- Issue 20, item 3: safety radii smaller than the bodies -------------------

/// A controller whose safety radius is below what the URDF footprints need is
/// refused at the line of its table, with the value, the minimum and where that
/// comes from; at the minimum it passes.
#[test]
fn a_safety_radius_below_the_bodies_is_refused_with_the_numbers_and_the_line() {
    let dir = scratch("radii");
    let urdf = support::repo()
        .join("robots/p3at.urdf")
        .display()
        .to_string();
    let robots = format!(
        "name = \"radii\"\n[robots.leader]\nurdf = \"{urdf}\"\nrole = \"leader\"\n[robots.f1]\nurdf = \"{urdf}\"\nleader = \"leader\"\n[process.lead]\nkind = \"controller\"\nrobot = \"leader\"\nparams = {{ strategy = \"path\", path = {{ waypoints = [[0.0, 0.0], [5.0, 0.0]] }} }}\n"
    );
    let cases = [
        (
            "r_n below two bodies",
            "[process.f1]\nkind = \"controller\"\nrobot = \"f1\"\n[process.f1.params]\nstrategy = \"flexible\"\nflexible = { r_n_m = 0.5 }\n",
            "flexible = { r_n_m = 0.5 }",
            "f1's controller flexible.r_n_m = 0.5 m is below 0.804 m, the sum of the circumscribed radii of f1's and leader's bodies, p3at.urdf's footprint (0.626 x 0.505 m about the base origin: 0.402 m each)",
        ),
        (
            "r_o below one body",
            "[process.f1]\nkind = \"controller\"\nrobot = \"f1\"\n[process.f1.params]\nstrategy = \"flexible\"\nflexible = { r_o_m = 0.3, r_n_m = 0.9 }\n",
            "flexible = { r_o_m = 0.3, r_n_m = 0.9 }",
            "f1's controller flexible.r_o_m = 0.3 m is below 0.402 m, the circumscribed radius of f1's body",
        ),
        (
            "chapter 4's rho_safe below one body",
            "[process.f1]\nkind = \"controller\"\nrobot = \"f1\"\n[process.f1.params]\nstrategy = \"leader_follower\"\nleader_follower = { rho_safe_m = 0.35 }\n",
            "leader_follower = { rho_safe_m = 0.35 }",
            "f1's controller leader_follower.rho_safe_m = 0.35 m is below 0.402 m",
        ),
    ];
    for (what, controller, line_text, want) in cases {
        let text = format!("{robots}{controller}");
        let manifest = dir.join("m.toml");
        std::fs::write(&manifest, &text).unwrap();
        let message = refused(&manifest, &[]);
        let line = line_of(&text, line_text);
        assert!(
            message.contains(&format!("m.toml:{line}: ")),
            "{what}: want line {line} in:\n{message}"
        );
        assert!(
            message.contains(want),
            "{what}: want {want:?} in:\n{message}"
        );
    }
    // At the minimum (and above), the same stack passes.
    let text = format!(
        "{robots}[process.f1]\nkind = \"controller\"\nrobot = \"f1\"\nparams = {{ strategy = \"flexible\", flexible = {{ r_n_m = 0.81 }} }}\n"
    );
    let manifest = dir.join("ok.toml");
    std::fs::write(&manifest, &text).unwrap();
    let output = echelon(&["check", manifest.to_str().unwrap()]);
    assert!(output.status.success(), "{}", stderr(&output));
}

#[test]
fn a_long_name_is_echoed_once_and_clipped() {
    let dir = scratch("long");
    let manifest = dir.join("long.toml");
    let name = "X".repeat(1 << 20);
    std::fs::write(
        &manifest,
        format!("name = \"l\"\n[process.{name}]\nkind = \"ticker\"\n"),
    )
    .unwrap();
    let message = refused(&manifest, &[]);
    assert!(message.len() < 4096, "{} bytes echoed", message.len());
    assert!(message.contains("long.toml:2:"), "{message}");
    assert!(message.contains("bytes in all"), "{message}");
}

#[test]
fn a_cause_is_said_once() {
    let domain = unique_domain("cause");
    let dir = scratch("cause");
    let manifest = dir.join("m.toml");
    std::fs::write(&manifest, minimal("")).unwrap();
    // The recorder, run by hand, asked to record onto a directory.
    let params = format!("path = \"{}\"", dir.display());
    let output = echelon(&[
        "node",
        "recorder",
        "--manifest",
        manifest.to_str().unwrap(),
        "--domain",
        domain.name(),
        "--params",
        &params,
    ]);
    let text = stderr(&output);
    assert_eq!(output.status.code(), Some(1), "{text}");
    let last = text.lines().last().unwrap_or_default();
    assert_eq!(
        last.matches("Is a directory").count(),
        1,
        "the cause is repeated:\n{last}"
    );
}

#[test]
fn record_to_a_directory_is_refused_before_anything_starts() {
    let domain = unique_domain("recdir");
    let dir = scratch("recdir");
    let manifest = dir.join("m.toml");
    std::fs::write(&manifest, minimal("duration_s = 30.0")).unwrap();
    let output = echelon(&[
        "launch",
        manifest.to_str().unwrap(),
        "--domain",
        domain.name(),
        "--record",
        dir.to_str().unwrap(),
    ]);
    let text = stderr(&output);
    assert_eq!(output.status.code(), Some(2), "{text}");
    assert!(text.contains(dir.to_str().unwrap()), "{text}");
    assert!(!text.contains("in domain"), "something started:\n{text}");
    // The same for a recorder's own `path`.
    let recorded = dir.join("recorded.toml");
    std::fs::write(
        &recorded,
        format!(
            "{}[process.recorder]\nkind = \"recorder\"\nparams = {{ path = \"{}\" }}\n",
            minimal("duration_s = 30.0"),
            dir.display()
        ),
    )
    .unwrap();
    let output = echelon(&[
        "launch",
        recorded.to_str().unwrap(),
        "--domain",
        domain.name(),
    ]);
    let text = stderr(&output);
    assert_eq!(output.status.code(), Some(2), "{text}");
    assert!(text.contains("is a directory"), "{text}");
    assert!(!text.contains("in domain"), "something started:\n{text}");
}

// --- Item 8: stacks that could never end ----------------------------------------

#[test]
fn a_lockstep_stack_without_a_simulator_is_refused() {
    let fixture = support::fixture("manifests/valid-include-nested.toml");
    let message = refused(&fixture, &["--set", "duration_s=1"]);
    assert!(
        message.contains("mode: a lockstep stack needs a simulator"),
        "{message}"
    );
    // It is the mode that is at fault: in real time the same stack runs.
    let output = echelon(&["check", fixture.to_str().unwrap(), "--set", "mode=realtime"]);
    assert!(output.status.success(), "{}", stderr(&output));
}

#[test]
fn a_lockstep_input_without_a_producer_in_its_domain_is_refused() {
    let manifest = support::repo().join("launch/sim/flexible_distributed.toml");
    // f1's computer no longer receives the tick.
    let message = refused(
        &manifest,
        &[
            "--set",
            "process.f1-hw-bridge.params.import=[{ from = 'sim', topics = ['f1/scan', 'f1/leader_detection', 'f1/base'] }]",
        ],
    );
    assert!(
        message.contains("process.f1-estimator")
            && message.contains("`sim/clock`")
            && message.contains("domain `f1`"),
        "{message}"
    );
    // The simulator's bridge no longer exports f1's base: f1-hw-bridge imports
    // it from a bridge that does not offer it.
    let message = refused(
        &manifest,
        &[
            "--set",
            "process.sim-bridge.params.export=['leader/scan', 'leader/base', 'leader/pose', 'f1/scan', 'f1/leader_detection', 'f2/scan', 'f2/leader_detection', 'f2/base', 'sim/clock']",
        ],
    );
    assert!(message.contains("`f1/base`"), "{message}");
    // A controlled robot without a controller: the simulator would wait for
    // its command every step.
    let flexible = support::repo().join("launch/sim/flexible.toml");
    let message = refused(&flexible, &["--set", "process.f2-controller.enabled=false"]);
    assert!(
        message.contains("process.sim") && message.contains("`f2/cmd`"),
        "{message}"
    );
}

#[test]
fn an_input_that_is_only_sampled_is_a_warning() {
    // Table 3.1 without r5's controller: the others' fleet/r5/pose input is
    // stale (r3 stops by its own rule), nothing waits for it.
    let manifest = support::repo().join("launch/sim/virtual_structure.toml");
    let output = echelon(&[
        "check",
        manifest.to_str().unwrap(),
        "--set",
        "process.r5-controller.enabled=false",
        "--set",
        "process.sim.params.controlled=['r1', 'r2', 'r3', 'r4']",
    ]);
    let text = stderr(&output);
    assert!(output.status.success(), "{text}");
    assert!(
        text.contains("warning") && text.contains("`fleet/r5/pose`"),
        "{text}"
    );
}

/// A chapter 3 reference faster than the robots can follow (a virtual leader
/// at 0.8 m/s for P3-ATs of v̄ = 1.2 m/s once left a robot 1.1 m behind its
/// slot to the end) is warned, robot by robot, at its controller's line,
/// with the numbers; Table 3.1's own reference is not.
#[test]
fn a_reference_faster_than_the_robots_can_follow_is_warned_with_the_numbers() {
    let manifest = support::repo().join("launch/sim/virtual_structure.toml");
    let path = manifest.to_str().unwrap();
    let shipped = stderr(&echelon(&["check", path]));
    assert!(!shipped.contains("cannot close"), "{shipped}");
    let output = echelon(&[
        "check",
        path,
        "--set",
        "process.virtual-leader.params.v_mps={ mean = 0.8, amplitude = 0.0, frequency_radps = 0.1 }",
    ]);
    let text = stderr(&output);
    assert!(output.status.success(), "{text}");
    let line = line_of(
        &std::fs::read_to_string(&manifest).unwrap(),
        "[process.r1-controller.params]",
    );
    let warning = text
        .lines()
        .find(|l| l.contains("r1 cannot close an error to its slot"))
        .unwrap_or_else(|| panic!("no warning for r1: {text}"));
    assert!(
        warning.contains(&format!("virtual_structure.toml:{line}:"))
            && warning.contains("0.80 m/s")
            && warning.contains("v̄ = 1.20 m/s"),
        "{warning}"
    );
}

// --- Item 9: limits --------------------------------------------------------------

#[test]
fn more_publishers_than_a_topic_takes_are_refused() {
    let dir = scratch("tickers");
    let mut text = String::from("name = \"many\"\n");
    for i in 0..1000 {
        text.push_str(&format!(
            "[process.t{i:04}]\nkind = \"ticker\"\nparams = {{ rate_hz = 1.0 }}\n"
        ));
    }
    let manifest = dir.join("many.toml");
    std::fs::write(&manifest, &text).unwrap();
    let message = refused(&manifest, &[]);
    assert!(
        message.contains("`demo/ticks` would have 1000 publishers")
            && message.contains("process.t0004")
            && message.contains("at most 4"),
        "{message}"
    );
    // The line of the first process beyond the limit.
    assert!(
        message.contains(&format!("many.toml:{}:", line_of(&text, "[process.t0004]"))),
        "{message}"
    );
}

#[test]
fn more_robots_than_the_simulator_holds_are_refused_before_any_urdf_is_read() {
    let dir = scratch("robots");
    // A URDF that is a file, but not a URDF: reading it would be an error of
    // its own, so the refusal must come from the count, before it is read.
    let broken = dir.join("broken.urdf");
    std::fs::write(&broken, "<robot name=").unwrap();
    let mut text = String::from("name = \"crowd\"\nmode = \"lockstep\"\n");
    for i in 0..1000 {
        text.push_str(&format!(
            "[robots.r{i:04}]\nurdf = \"{}\"\nstart = {{ x_m = {}.0 }}\n",
            broken.display(),
            i * 2
        ));
    }
    text.push_str("[process.sim]\nkind = \"sim\"\nends_stack = true\n");
    let manifest = dir.join("crowd.toml");
    std::fs::write(&manifest, &text).unwrap();
    let message = refused(&manifest, &[]);
    assert!(
        message.contains("1000 robots") && message.contains("at most 16"),
        "{message}"
    );
    assert!(!message.contains("broken.urdf"), "{message}");
}

// --- Item 10: shared memory ------------------------------------------------------

#[test]
fn too_little_shared_memory_is_refused_before_anything_starts() {
    let domain = unique_domain("shm");
    let manifest = support::repo().join("launch/sim/flexible.toml");
    let output = echelon_with(
        &[
            "launch",
            manifest.to_str().unwrap(),
            "--domain",
            domain.name(),
        ],
        &[(
            interfaces::runtime::Domain::SHARED_MEMORY_FREE_ENV,
            "1048576",
        )],
    );
    let text = stderr(&output);
    assert_eq!(output.status.code(), Some(2), "{text}");
    assert!(
        text.contains("needs about") && text.contains("has 1.0 MiB free"),
        "{text}"
    );
    assert!(!text.contains("in domain"), "something started:\n{text}");
}

/// The estimate is a bound from above on what Table 5.1 really takes (5.5 MiB
/// measured at the end of a run), and small enough that the stack is not refused
/// in a container's default 64 MiB `/dev/shm`.
#[test]
fn the_shared_memory_estimate_of_table_5_1_is_a_useful_bound() {
    let manifest = echelon::manifest::load(
        &support::repo().join("launch/sim/flexible.toml"),
        &[],
        &echelon::registry::kind_specs(),
    )
    .unwrap();
    let nodes = echelon::registry::stack_nodes(&manifest).unwrap();
    let bytes = echelon::manifest::stack::shared_memory_bytes(&nodes);
    assert!(bytes >= 5_783_552, "{bytes} bytes");
    assert!(bytes <= 32 << 20, "{bytes} bytes");
}

// --- Item 5: the simulator in lockstep -------------------------------------------

#[test]
fn a_restart_policy_on_a_lockstep_simulator_is_refused() {
    let manifest = support::repo().join("launch/sim/flexible.toml");
    let message = refused(
        &manifest,
        &["--set", "process.sim.restart={ policy = 'on-failure' }"],
    );
    assert!(
        message.contains("process.sim.restart")
            && message.contains("cannot be restarted")
            && message.contains("t = 0"),
        "{message}"
    );
    let message = refused(&manifest, &["--set", "process.sim.required=false"]);
    assert!(message.contains("process.sim.required"), "{message}");
    // In real time a restart is the user's choice.
    let output = echelon(&[
        "check",
        manifest.to_str().unwrap(),
        "--set",
        "mode=realtime",
        "--set",
        "process.sim.restart={ policy = 'on-failure' }",
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
}

#[test]
fn a_dead_simulator_ends_the_stack_with_exit_1_and_a_finished_recording() {
    let domain = unique_domain("deadsim");
    let dir = scratch("deadsim");
    let path = dir.join("run.mcap");
    // The leader on its path, for 600 s of stack time: killed long before.
    let manifest = crate::record::lockstep_manifest("dead-sim", 600.0, 3);
    let mut stack =
        LaunchedStack::launch(&manifest, &domain, &["--record", path.to_str().unwrap()]);
    let newest = support::wait_for_stack_time(&mut stack, &domain, 3_000_000_000, RUN_TIMEOUT);
    assert!(newest >= 3_000_000_000, "{:#?}", stack.drain_log());
    let pid = support::pid_of(&mut stack, "sim");
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
    assert!(wait_until(RUN_TIMEOUT, || !pid_alive(pid as u32)));
    let status = stack
        .wait_exit(RUN_TIMEOUT)
        .expect("the stack went on without its simulator");
    assert_eq!(status.code(), Some(1), "{:#?}", stack.log);

    let output = echelon(&["report", path.to_str().unwrap(), "--json"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(
        report["truncated"],
        serde_json::Value::Bool(false),
        "the recording was not finished: {report:#}"
    );
    assert!(
        report["duration_s"].as_f64().unwrap() >= 1.0,
        "{}",
        report["duration_s"]
    );
}

// --- The declarations against the running processes -----------------------------

/// Per (domain, topic): the names of the processes publishing and subscribing.
type Live = BTreeMap<(String, String), (Vec<String>, Vec<String>)>;

/// Publishers and subscribers of one live topic, by node id, through a port
/// factory of the topic's own type.
fn ports_of<T: interfaces::msg::Message + std::fmt::Debug>(
    node: &iceoryx2::node::Node<ipc::Service>,
    name: &str,
) -> Option<(Vec<u128>, Vec<u128>)> {
    let service = node
        .service_builder(&ServiceName::new(name).ok()?)
        .publish_subscribe::<T>()
        .open()
        .ok()?;
    let mut publishers = Vec::new();
    let mut subscribers = Vec::new();
    service.dynamic_config().list_publishers(|p| {
        publishers.push(p.node_id.value());
        CallbackProgression::Continue
    });
    service.dynamic_config().list_subscribers(|s| {
        subscribers.push(s.node_id.value());
        CallbackProgression::Continue
    });
    Some((publishers, subscribers))
}

/// What the processes of `domain` really opened.
fn live_graph(domain: &interfaces::runtime::Domain, label: &str, into: &mut Live) {
    let config = domain.iceoryx_config().unwrap();
    let node = NodeBuilder::new()
        .name(&NodeName::new("graph-watcher").unwrap())
        .config(&config)
        .create::<ipc::Service>()
        .unwrap();
    let mut names_by_id = BTreeMap::new();
    let _ = iceoryx2::node::Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Alive(view) = state
            && let Some(details) = view.details().as_ref()
        {
            names_by_id.insert(view.id().value(), details.name().as_str().to_owned());
        }
        CallbackProgression::Continue
    });
    let mut topics = Vec::new();
    ipc::Service::list(&config, |details| {
        if let iceoryx2::service::static_config::messaging_pattern::MessagingPattern::PublishSubscribe(c) =
            details.static_details.messaging_pattern()
        {
            topics.push((
                details.static_details.name().as_str().to_owned(),
                c.message_type_details().payload.type_name().to_string(),
            ));
        }
        CallbackProgression::Continue
    })
    .unwrap();
    for (name, type_name) in topics {
        use interfaces::msg::*;
        let ports = match type_name.as_str() {
            t if t == LaserScan::TYPE_NAME => ports_of::<LaserScan>(&node, &name),
            t if t == LeaderDetection::TYPE_NAME => ports_of::<LeaderDetection>(&node, &name),
            t if t == BaseState::TYPE_NAME => ports_of::<BaseState>(&node, &name),
            t if t == BaseCommand::TYPE_NAME => ports_of::<BaseCommand>(&node, &name),
            t if t == RelativePoseEstimate::TYPE_NAME => {
                ports_of::<RelativePoseEstimate>(&node, &name)
            }
            t if t == LeaderTrack::TYPE_NAME => ports_of::<LeaderTrack>(&node, &name),
            t if t == Reference::TYPE_NAME => ports_of::<Reference>(&node, &name),
            t if t == LocalisationPose::TYPE_NAME => ports_of::<LocalisationPose>(&node, &name),
            t if t == FormationReference::TYPE_NAME => ports_of::<FormationReference>(&node, &name),
            t if t == Tick::TYPE_NAME => ports_of::<Tick>(&node, &name),
            t if t == ControlStatus::TYPE_NAME => ports_of::<ControlStatus>(&node, &name),
            t if t == GroundTruth::TYPE_NAME => ports_of::<GroundTruth>(&node, &name),
            t if t == BridgeStatus::TYPE_NAME => ports_of::<BridgeStatus>(&node, &name),
            other => panic!("{name}: unknown type {other}"),
        };
        let Some((publishers, subscribers)) = ports else {
            continue;
        };
        let named = |ids: Vec<u128>| {
            let mut names: Vec<String> = ids
                .iter()
                .map(|id| {
                    names_by_id
                        .get(id)
                        .cloned()
                        .unwrap_or_else(|| format!("?{id}"))
                })
                .collect();
            names.sort();
            names
        };
        into.insert(
            (label.to_owned(), name),
            (named(publishers), named(subscribers)),
        );
    }
}

/// What the kinds declare for `manifest` with `sets`, in the same shape.
fn declared_graph(manifest: &Path, sets: &[String]) -> Live {
    let manifest =
        echelon::manifest::load(manifest, sets, &echelon::registry::kind_specs()).unwrap();
    let nodes = echelon::registry::stack_nodes(&manifest).unwrap();
    let mut graph = Live::new();
    for node in &nodes {
        let label = node.domain.unwrap_or("-").to_owned();
        for (topic, buffer) in node.ports.opened() {
            let entry = graph
                .entry((label.clone(), topic.name.clone()))
                .or_default();
            match buffer {
                None => entry.0.push(node.process.to_owned()),
                Some(_) => entry.1.push(node.process.to_owned()),
            }
        }
    }
    for (publishers, subscribers) in graph.values_mut() {
        publishers.sort();
        subscribers.sort();
    }
    graph
}

/// The differences between two graphs, for a message.
fn diff(declared: &Live, live: &Live) -> Vec<String> {
    let mut out = Vec::new();
    for key in declared.keys().chain(live.keys()) {
        let (a, b) = (declared.get(key), live.get(key));
        if a != b
            && !out
                .iter()
                .any(|l: &String| l.starts_with(&format!("{key:?}")))
        {
            out.push(format!("{key:?}: declared {a:?}, running {b:?}"));
        }
    }
    out
}

/// Launches `rel` with `sets`, waits until it is up and every domain's ports
/// are what the kinds declare (a bridge's imports appear once their exporter
/// offers them), then stops it. Returns the bytes of shared memory the stack's
/// files took by then.
fn assert_live_graph_is_declared(rel: &str, tag: &str, sets: &[String]) -> u64 {
    let domain = unique_domain(tag);
    let manifest = support::repo().join(rel);
    // Long enough not to end while it is looked at (it is stopped).
    let mut sets = sets.to_vec();
    sets.push("duration_s=3600".to_owned());
    let declared = declared_graph(&manifest, &sets);
    // Recorded into a scratch file (a manifest's recorder would write runs/ here).
    let record = scratch(tag).join("run.mcap").display().to_string();
    let mut args: Vec<&str> = vec!["--record", &record];
    for set in &sets {
        args.push("--set");
        args.push(set);
    }
    let mut stack = LaunchedStack::launch(&manifest, &domain, &args);
    let up = wait_until(RUN_TIMEOUT, || {
        stack.drain_log().iter().any(|l| l.contains(" up: "))
            || stack.child.try_wait().unwrap().is_some()
    });
    assert!(up, "{rel} did not come up: {:#?}", stack.log);
    let labels: Vec<String> = declared.keys().map(|(d, _)| d.clone()).collect();
    let mut live = Live::new();
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        live.clear();
        for label in labels.iter().collect::<std::collections::BTreeSet<_>>() {
            let d = if label == "-" {
                (*domain).clone()
            } else {
                domain.sub(label).unwrap()
            };
            live_graph(&d, label, &mut live);
        }
        // The test's own watcher opens no port; tools are not in the manifest.
        if live == declared || Instant::now() >= deadline {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let shm = shared_memory_in_use(&domain, &labels);
    stack.interrupt();
    let _ = stack.wait_exit(RUN_TIMEOUT);
    assert!(
        live == declared,
        "{rel}: the running stack is not what its kinds declare:\n{}",
        diff(&declared, &live).join("\n")
    );
    shm
}

/// The bytes of `/dev/shm` that the files of `domain` and its sub-domains take.
fn shared_memory_in_use(domain: &interfaces::runtime::Domain, labels: &[String]) -> u64 {
    use std::os::unix::fs::MetadataExt;
    let prefixes: Vec<String> = labels
        .iter()
        .map(|l| {
            if l == "-" {
                domain.prefix()
            } else {
                domain.sub(l).unwrap().prefix()
            }
        })
        .collect();
    let mut bytes = 0;
    for entry in std::fs::read_dir("/dev/shm").unwrap().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if prefixes.iter().any(|p| name.starts_with(p))
            && let Ok(metadata) = entry.metadata()
        {
            bytes += metadata.blocks() * 512;
        }
    }
    bytes
}

#[test]
fn a_running_stack_opens_what_its_kinds_declare() {
    let flexible = "launch/sim/flexible.toml";
    let in_use = assert_live_graph_is_declared(flexible, "graph51", &[]);
    let manifest = echelon::manifest::load(
        &support::repo().join(flexible),
        &[],
        &echelon::registry::kind_specs(),
    )
    .unwrap();
    let estimate = echelon::manifest::stack::shared_memory_bytes(
        &echelon::registry::stack_nodes(&manifest).unwrap(),
    );
    assert!(
        estimate >= in_use,
        "Table 5.1 took {in_use} bytes of shared memory, more than the {estimate} estimated"
    );
    assert_live_graph_is_declared("launch/sim/virtual_structure.toml", "graph31", &[]);
    assert_live_graph_is_declared("launch/sim/leader_follower.toml", "graph41", &[]);
    let (sim_port, leader_port) = crate::distributed::free_ports();
    assert_live_graph_is_declared(
        "launch/sim/flexible_distributed.toml",
        "graphd",
        &crate::distributed::endpoints(sim_port, leader_port),
    );
}
