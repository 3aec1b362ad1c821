//! The manifest fixtures (`tests/fixtures/manifests/`), loaded with a fake registry of two
//! kinds. Every `invalid-*.toml` says on its first lines what it must fail with:
//!
//! ```text
//! # expect: FILE:LINE KEY KIND      (KEY `-` for the document itself)
//! # message: a fragment of the printed message
//! ```

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use super::*;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
struct TickerParams {
    rate_hz: f64,
    label: Option<u32>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
struct RelayParams {
    input: String,
    output: String,
}

/// As the real registry does it: serde first, then the node's own checks (whose errors have
/// no span of their own).
fn check_ticker(params: ParamsDeserializer<'_>) -> Result<(), toml::de::Error> {
    let params = TickerParams::deserialize(params)?;
    if params.rate_hz > 0.0 {
        Ok(())
    } else {
        Err(serde::de::Error::custom(format!(
            "rate_hz must be positive, got {}",
            params.rate_hz
        )))
    }
}

const KINDS: &[KindSpec] = &[
    KindSpec {
        name: "ticker",
        check_params: check_ticker,
    },
    KindSpec::new::<RelayParams>("relay"),
];

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/manifests")
}

fn load_fixture(name: &str, sets: &[&str]) -> Result<Manifest, ManifestError> {
    let sets: Vec<String> = sets.iter().map(|s| (*s).to_owned()).collect();
    load(&fixtures().join(name), &sets, KINDS)
}

fn fixture_names(prefix: &str) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(fixtures())
        .unwrap()
        .map(|entry| entry.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|name| name.starts_with(prefix) && name.ends_with(".toml"))
        .collect();
    names.sort();
    names
}

struct Expectation {
    file: String,
    line: usize,
    key: String,
    kind: String,
    message: String,
}

fn expectation(fixture: &str) -> Expectation {
    // Lossy: a fixture may be invalid UTF-8 on purpose (after its two header lines).
    let text =
        String::from_utf8_lossy(&std::fs::read(fixtures().join(fixture)).unwrap()).into_owned();
    let mut lines = text.lines();
    let expect = lines
        .next()
        .and_then(|l| l.strip_prefix("# expect: "))
        .unwrap_or_else(|| panic!("{fixture}: line 1 must be `# expect: FILE:LINE KEY KIND`"));
    let message = lines
        .next()
        .and_then(|l| l.strip_prefix("# message: "))
        .unwrap_or_else(|| panic!("{fixture}: line 2 must be `# message: FRAGMENT`"));
    let fields: Vec<&str> = expect.split_whitespace().collect();
    let [location, key, kind] = fields[..] else {
        panic!("{fixture}: bad expect line {expect:?}");
    };
    let (file, line) = location.rsplit_once(':').unwrap();
    Expectation {
        file: file.to_owned(),
        line: line.parse().unwrap(),
        key: if key == "-" {
            String::new()
        } else {
            key.to_owned()
        },
        kind: kind.to_owned(),
        message: message.to_owned(),
    }
}

#[test]
fn every_invalid_fixture_fails_at_its_file_line_and_key() {
    let names = fixture_names("invalid-");
    assert!(names.len() >= 40, "fixtures went missing: {names:?}");
    let mut failures = Vec::new();
    for name in &names {
        let want = expectation(name);
        let error = match load_fixture(name, &[]) {
            Ok(_) => {
                failures.push(format!("{name}: loaded, expected an error"));
                continue;
            }
            Err(error) => error,
        };
        let shown = error.to_string();
        let file = error
            .file()
            .and_then(Path::file_name)
            .map(|f| f.to_string_lossy().into_owned());
        let mut wrong = Vec::new();
        if file.as_deref() != Some(want.file.as_str()) {
            wrong.push(format!("file {file:?} != {:?}", want.file));
        }
        if error.line() != Some(want.line) {
            wrong.push(format!("line {:?} != {}", error.line(), want.line));
        }
        if error.key != want.key {
            wrong.push(format!("key {:?} != {:?}", error.key, want.key));
        }
        if error.kind.as_str() != want.kind {
            wrong.push(format!("kind {} != {}", error.kind, want.kind));
        }
        if !shown.contains(&want.message) {
            wrong.push(format!("message lacks {:?}", want.message));
        }
        let prefix = match &error.key[..] {
            "" => format!("{}:{}: ", error.file().unwrap().display(), want.line),
            key => format!("{}:{}: {key}: ", error.file().unwrap().display(), want.line),
        };
        if !shown.starts_with(&prefix) {
            wrong.push(format!("does not start with {prefix:?}"));
        }
        if shown.contains('\n') {
            wrong.push("is not one line".to_owned());
        }
        if !wrong.is_empty() {
            failures.push(format!(
                "{name}: {}\n    printed: {shown}",
                wrong.join("; ")
            ));
        }
    }
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
}

#[test]
fn every_valid_fixture_loads() {
    let names = fixture_names("valid-");
    assert!(names.len() >= 3);
    for name in names {
        if let Err(error) = load_fixture(&name, &[]) {
            panic!("{name}: {error}");
        }
    }
}

fn names(manifest: &Manifest) -> Vec<&str> {
    manifest.processes.iter().map(|p| p.name.as_str()).collect()
}

#[test]
fn minimal_manifest_takes_the_defaults() {
    let manifest = load_fixture("valid-minimal.toml", &[]).unwrap();
    assert_eq!(manifest.name, "minimal");
    assert_eq!(manifest.mode, Mode::Realtime);
    assert_eq!(manifest.seed, 0);
    assert_eq!(manifest.duration, None);
    assert_eq!(manifest.world, None);
    assert!(manifest.robots.is_empty());
    let ticker = manifest.process("ticker").unwrap();
    assert_eq!(ticker.kind, "ticker");
    assert_eq!(ticker.robot, None);
    assert!(ticker.after.is_empty());
    assert!(ticker.required);
    assert!(!ticker.ends_stack);
    assert_eq!(ticker.ready_timeout, Duration::from_secs(10));
    assert_eq!(ticker.restart, RestartPolicy::Never);
    assert_eq!(ticker.realtime, None);
    assert_eq!(ticker.params["rate_hz"].as_float(), Some(10.0));
}

#[test]
fn full_manifest_has_every_value_and_a_start_order() {
    let manifest = load_fixture("valid-full.toml", &[]).unwrap();
    assert_eq!(manifest.name, "full-demo");
    assert_eq!(manifest.seed, 7);
    assert_eq!(manifest.duration, Some(Duration::from_secs(3)));
    assert_eq!(manifest.world, Some(fixtures().join("world-flat.toml")));
    assert_eq!(
        names(&manifest),
        ["sim", "ticker", "a-relay", "b-relay", "z-free"]
    );

    let leader = &manifest.robots["leader"];
    assert_eq!(leader.role, Role::Leader);
    assert_eq!(leader.urdf, Some(fixtures().join("robot-p3at.urdf")));
    assert_eq!(leader.start.theta_deg, 90.0);
    assert!((leader.start.theta_rad() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    let r1 = &manifest.robots["r1"];
    assert_eq!(
        (r1.start.x_m, r1.start.y_m, r1.start.theta_deg),
        (-1.0, 1.0, 0.0)
    );
    assert_eq!(
        (r1.role, r1.leader.as_deref()),
        (Role::Follower, Some("leader"))
    );

    let sim = manifest.process("sim").unwrap();
    assert!(sim.ends_stack);
    assert_eq!(sim.ready_timeout, Duration::from_millis(2500));
    let ticker = manifest.process("ticker").unwrap();
    assert_eq!(ticker.robot.as_deref(), Some("leader"));
    assert_eq!(
        ticker.restart,
        RestartPolicy::OnFailure {
            max_restarts: 3,
            backoff: Duration::from_millis(200),
            max_backoff: Duration::from_secs(5),
        }
    );
    assert_eq!(
        ticker.realtime,
        Some(Realtime {
            priority: Some(50),
            cpus: vec![1],
            lock_memory: true
        })
    );
    assert_eq!(ticker.params["label"].as_integer(), Some(3));
    let b_relay = manifest.process("b-relay").unwrap();
    assert!(!b_relay.required);
    assert_eq!(b_relay.after, ["ticker", "sim"]);
    assert_eq!(b_relay.params["output"].as_str(), Some("r1/stamp"));
}

#[test]
fn start_order_respects_after() {
    for name in fixture_names("valid-")
        .iter()
        .chain(&["include-override.toml".to_owned()])
    {
        let manifest = load_fixture(name, &[]).unwrap();
        let order = names(&manifest);
        for (position, process) in manifest.processes.iter().enumerate() {
            for dependency in &process.after {
                let before = order.iter().position(|n| n == dependency).unwrap();
                assert!(
                    before < position,
                    "{name}: {} starts before {dependency}",
                    process.name
                );
            }
        }
    }
}

#[test]
fn include_override_takes_effect() {
    let manifest = load_fixture("include-override.toml", &[]).unwrap();
    assert_eq!(manifest.name, "include-demo");
    assert_eq!(manifest.mode, Mode::Lockstep, "from the included file");
    assert_eq!(manifest.seed, 42, "overridden");
    assert_eq!(manifest.world, Some(fixtures().join("world-flat.toml")));
    assert_eq!(
        names(&manifest),
        ["sim", "ticker", "relay", "logger"],
        "debug is disabled"
    );

    let ticker = manifest.process("ticker").unwrap();
    assert_eq!(
        ticker.params["rate_hz"].as_float(),
        Some(20.0),
        "overridden"
    );
    assert_eq!(ticker.robot.as_deref(), Some("r0"), "kept from the base");
    assert_eq!(ticker.after, ["sim"]);
    assert!(matches!(
        ticker.restart,
        RestartPolicy::OnFailure {
            max_restarts: 2,
            ..
        }
    ));
    assert_eq!(
        manifest.process("sim").unwrap().params["label"].as_integer(),
        Some(1)
    );
}

#[test]
fn nested_includes_resolve_paths_relative_to_each_file() {
    let manifest = load_fixture("valid-include-nested.toml", &[]).unwrap();
    assert_eq!(manifest.name, "nested");
    assert_eq!(manifest.seed, 42);
    assert_eq!(manifest.duration, Some(Duration::from_millis(1500)));
    assert_eq!(
        manifest.robots["r1"].urdf,
        Some(fixtures().join("common/../robot-p3at.urdf")),
        "relative to common/, where it is written"
    );
    assert_eq!(
        manifest.robots["r0"].urdf,
        Some(fixtures().join("common/../robot-p3at.urdf"))
    );
    let ticker = manifest.process("ticker").unwrap();
    assert_eq!(ticker.params["rate_hz"].as_float(), Some(20.0));
    assert_eq!(ticker.params["label"].as_integer(), Some(9));
}

#[test]
fn set_overrides_after_includes() {
    let manifest = load_fixture(
        "include-override.toml",
        &[
            "process.ticker.params.rate_hz=10",
            "seed=3",
            "seed=5",
            "duration_s=1.5",
            "mode=realtime",
        ],
    )
    .unwrap();
    let ticker = manifest.process("ticker").unwrap();
    // A TOML integer: node params deserialize it into an f64 as they would `10.0`.
    assert_eq!(ticker.params["rate_hz"].as_integer(), Some(10));
    assert_eq!(manifest.seed, 5, "the last --set wins");
    assert_eq!(manifest.duration, Some(Duration::from_millis(1500)));
    assert_eq!(manifest.mode, Mode::Realtime);
}

#[test]
fn set_merges_tables_and_can_disable_a_process() {
    let manifest = load_fixture(
        "valid-full.toml",
        &[
            "process.ticker.realtime={ priority = 10 }",
            "process.z-free.enabled=false",
            "process.ticker.robot=r1",
            "process.ticker.after=[]",
        ],
    )
    .unwrap();
    let ticker = manifest.process("ticker").unwrap();
    let realtime = ticker.realtime.as_ref().unwrap();
    assert_eq!(realtime.priority, Some(10));
    assert_eq!(realtime.cpus, [1], "kept: inline tables merge too");
    assert_eq!(
        ticker.robot.as_deref(),
        Some("r1"),
        "a bare word is a string"
    );
    assert!(manifest.process("z-free").is_none());
    assert_eq!(names(&manifest), ["sim", "ticker", "a-relay", "b-relay"]);
}

#[test]
fn set_errors_name_the_argument() {
    let cases: &[(&str, ErrorKind, &str)] = &[
        (
            "seed",
            ErrorKind::BadSet,
            "`--set seed`: expected KEY=VALUE",
        ),
        (
            "process..x=1",
            ErrorKind::BadSet,
            "`--set process..x=1`: invalid key `process..x`",
        ),
        (
            "na me=x",
            ErrorKind::BadSet,
            "`--set na me=x`: invalid key `na me`",
        ),
        (
            "include=other.toml",
            ErrorKind::BadSet,
            "`--set include=other.toml`: `include` cannot be set",
        ),
        (
            "process.ticker.rate=10",
            ErrorKind::UnknownKey,
            "`--set process.ticker.rate=10`: process.ticker: unknown key `rate` (expected one of kind,",
        ),
        (
            "seed=x",
            ErrorKind::WrongType,
            "`--set seed=x`: seed: wrong type: found string \"x\", expected u64",
        ),
        (
            "duration_s=-2",
            ErrorKind::InvalidValue,
            "`--set duration_s=-2`: duration_s: must be a positive",
        ),
        (
            "process.ticker.params.rate_hz=fast",
            ErrorKind::InvalidParams,
            "`--set process.ticker.params.rate_hz=fast`: process.ticker.params.rate_hz: invalid `ticker` params: wrong type",
        ),
        (
            "process.ticker.params.rte=1",
            ErrorKind::InvalidParams,
            "`--set process.ticker.params.rte=1`: process.ticker.params: invalid `ticker` params: unknown key `rte`",
        ),
        (
            "world=nope.toml",
            ErrorKind::InvalidValue,
            "`--set world=nope.toml`: world: world file `nope.toml` not found (looked for nope.toml)",
        ),
    ];
    for (set, kind, shown) in cases {
        let error = load_fixture("valid-full.toml", &[set]).unwrap_err();
        assert_eq!(error.kind, *kind, "--set {set}: {error}");
        assert_eq!(
            error.origin,
            Origin::Set((*set).to_owned()),
            "--set {set}: {error}"
        );
        assert!(
            error.to_string().starts_with(shown),
            "--set {set}:\n  got  {error}\n  want {shown}…"
        );
    }
}

#[test]
fn set_replaces_a_bad_value_before_it_is_typed() {
    let error = load_fixture("invalid-wrong-type-seed.toml", &["seed=3"]).unwrap();
    assert_eq!(
        error.seed, 3,
        "a --set replaces the bad value before it is typed"
    );
}

#[test]
fn missing_root_file_is_an_io_error() {
    let error = load_fixture("no-such-manifest.toml", &[]).unwrap_err();
    assert_eq!(error.kind, ErrorKind::Io);
    assert_eq!(error.line(), None);
    assert!(
        error
            .to_string()
            .contains("no-such-manifest.toml: cannot read the manifest"),
        "{error}"
    );
}

#[test]
fn resolved_text_round_trips_and_is_deterministic() {
    let manifest = load_fixture("valid-full.toml", &["seed=18446744073709551615"]).unwrap();
    assert_eq!(manifest.seed, u64::MAX);
    let text = manifest.to_toml_string();
    assert_eq!(
        text,
        load_fixture("valid-full.toml", &["seed=18446744073709551615"])
            .unwrap()
            .to_toml_string()
    );
    // Paths in it are resolved already (absolute here), so the directory given does not matter.
    let reloaded = load_str(&manifest.path, text.clone(), &[], KINDS)
        .unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert_eq!(reloaded, manifest, "\n{text}");

    let nested = load_fixture("valid-include-nested.toml", &[]).unwrap();
    let reloaded = load_str(&nested.path, nested.to_toml_string(), &[], KINDS).unwrap();
    assert_eq!(reloaded, nested);
}

#[test]
fn load_str_reports_the_given_path() {
    let error = load_str(
        Path::new("launch/bad.toml"),
        "name = \"x\"\n\n[process.t]\nkind = \"ticker\"\nrate = 1\n".to_owned(),
        &[],
        KINDS,
    )
    .unwrap_err();
    assert_eq!(
        error.to_string(),
        "launch/bad.toml:5: process.t: unknown key `rate` (expected one of kind, robot, domain, after, required, \
         ends_stack, ready_timeout_s, restart, realtime, enabled, params)"
    );
}

#[test]
#[ignore = "prints every fixture's message, for reading"]
fn print_fixture_messages() {
    for name in fixture_names("invalid-") {
        println!("{}", load_fixture(&name, &[]).unwrap_err());
    }
}

#[test]
fn a_process_domain_is_kept_and_a_bad_one_is_refused_at_its_line() {
    let text = |domain: &str| {
        format!(
            "name = \"x\"\n\n[process.t]\nkind = \"ticker\"\ndomain = \"{domain}\"\nparams = {{ rate_hz = 1.0 }}\n"
        )
    };
    let ok = load_str(Path::new("d.toml"), text("f1"), &[], KINDS).unwrap();
    assert_eq!(ok.processes[0].domain.as_deref(), Some("f1"));
    // It survives the round trip to the children.
    let again = load_str(Path::new("d.toml"), ok.to_toml_string(), &[], KINDS).unwrap();
    assert_eq!(again, ok);
    for bad in ["f_1", "", "a-very-long-name"] {
        let error = load_str(Path::new("d.toml"), text(bad), &[], KINDS).unwrap_err();
        let message = error.to_string();
        assert!(
            message.starts_with("d.toml:5: process.t.domain"),
            "{bad:?}: {message}"
        );
    }
}

#[test]
fn errors_found_after_loading_are_at_the_line_of_their_table() {
    let manifest = load_fixture("valid-include-nested.toml", &[]).unwrap();
    // [process.relay] is written in include-base.toml, included from include-override.toml.
    let error = manifest.error_at(&["process", "relay", "params"], ErrorKind::Stack, "x");
    let text = std::fs::read_to_string(fixtures().join("include-base.toml")).unwrap();
    let line = text
        .lines()
        .position(|l| l == "[process.relay.params]")
        .unwrap()
        + 1;
    assert_eq!(error.line(), Some(line), "{error}");
    assert!(
        error.file().unwrap().ends_with("include-base.toml"),
        "{error}"
    );
    let (includer, _) = error.included_from.clone().unwrap();
    assert!(includer.ends_with("include-override.toml"), "{error}");
    assert_eq!(error.key, "process.relay.params");
    // A key that is not written anywhere is at its nearest written table.
    let error = manifest.error_at(
        &["process", "relay", "nothing", "here"],
        ErrorKind::Stack,
        "x",
    );
    assert_eq!(
        error.line(),
        manifest
            .error_at(&["process", "relay"], ErrorKind::Stack, "x")
            .line()
    );
    // A --set value is at its argument.
    let manifest = load_fixture("valid-minimal.toml", &["seed=4"]).unwrap();
    let error = manifest.error_at(&["seed"], ErrorKind::Stack, "x");
    assert_eq!(error.origin, Origin::Set("seed=4".to_owned()));
}

#[test]
fn bytes_that_are_not_utf8_are_refused_at_their_line() {
    let error = load_bytes(
        Path::new("m.toml"),
        b"name = \"x\"\n\n[process.t]\nkind = \"tick\xc3er\"\n".to_vec(),
        &[],
        KINDS,
    )
    .unwrap_err();
    assert_eq!(error.kind, ErrorKind::Syntax);
    assert_eq!(error.line(), Some(4), "{error}");
    assert!(error.to_string().starts_with("m.toml:4: "), "{error}");
}

#[test]
fn what_is_echoed_is_clipped() {
    let name = "Q".repeat(1 << 20);
    let error = load_str(
        Path::new("m.toml"),
        format!("name = \"x\"\n[process.{name}]\nkind = \"ticker\"\n"),
        &[],
        KINDS,
    )
    .unwrap_err();
    let shown = error.to_string();
    assert!(shown.len() < 1024, "{} bytes", shown.len());
    assert!(shown.starts_with("m.toml:2: process.QQQ"), "{shown}");
    // The name in the key and in the message, each clipped.
    assert_eq!(shown.matches(" bytes in all]").count(), 2, "{shown}");
    // Short text is left alone.
    assert_eq!(error::clip("a `b`  c"), "a `b`  c");
}

#[test]
fn a_chain_of_causes_says_each_once() {
    let io = std::io::Error::other("Is a directory (os error 21)");
    let error = anyhow::Error::new(io)
        .context("cannot create run.mcap: Is a directory (os error 21)")
        .context("recorder: cannot create run.mcap: Is a directory (os error 21)")
        .context("recorder failed");
    assert_eq!(
        chain_text(&error),
        "recorder failed: recorder: cannot create run.mcap: Is a directory (os error 21)"
    );
}
