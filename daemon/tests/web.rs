//! `ptbd web` as a person sees it: headless Chromium (the system's /usr/bin/chromium, driven by
//! the pinned playwright-core of tools/web-check) loads the page during a lock-step run of a
//! real `ptbd serve` and `bed-sim` (processes, Zenoh on loopback), with every request outside
//! the page's own server refused: the page shows the bed RUNNING, then FINISHED with the run's
//! system work as the service's status has it. Screenshots in the test's scratch directory.
//! Skips, saying so, only where /usr/bin/chromium is absent (.ci/run installs it).

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{arm_and_start, bed_sim_binary, ctl, eighty_second_test, scratch, web, Proc};

const CONFIGS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs");
const CHECK: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../tools/web-check");

#[test]
fn the_page_shows_a_lockstep_run_going_running_then_finished_with_its_system_work() {
    if !Path::new("/usr/bin/chromium").exists() {
        eprintln!("SKIPPED: /usr/bin/chromium is absent (apt-get install chromium)");
        return;
    }
    assert!(
        Path::new(CHECK)
            .join("node_modules/playwright-core")
            .is_dir(),
        "tools/web-check needs `npm ci --prefix tools/web-check` (scripts/test runs it)"
    );
    let dir = scratch("web-chromium");
    let config = dir.join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "[bed]\nid = \"web1\"\n[zenoh]\nlisten = [\"tcp/127.0.0.1:0\"]\n[run]\nclock = \"lockstep\"\n\
             data_dir = {:?}\ntests_dir = \".\"\nstate_rate_hz = 20\n",
            dir.join("data").to_str().unwrap()
        ),
    )
    .unwrap();
    let (_service, a) = common::listening(common::serve_command(&config));
    let _bed = Proc(
        Command::new(bed_sim_binary())
            .args([
                "--config",
                &format!("{CONFIGS}/bed-sim/parallel-hybrid.toml"),
            ])
            .args(["--bed-id", "web1", "--connect", &a])
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let (_web, url) = web(&a);
    let test = eighty_second_test(&dir);
    let deadline = Instant::now() + Duration::from_secs(30);
    while !ctl(&a, "web1", &["load", test.to_str().unwrap()]).contains("LOADED") {
        assert!(Instant::now() < deadline, "never loaded");
        std::thread::sleep(Duration::from_millis(300));
    }
    // The browser opens the page before the run starts and watches it to its end.
    let check = Command::new("node")
        .arg(Path::new(CHECK).join("check.mjs"))
        .args([&url, "web1", dir.to_str().unwrap(), "240"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run node ({e}): this test needs Node.js"));
    // Started once the page shows the loaded test (the browser takes seconds to start).
    let ready = dir.join("ready");
    let deadline = Instant::now() + Duration::from_secs(120);
    while !ready.exists() {
        assert!(Instant::now() < deadline, "the page never showed LOADED");
        std::thread::sleep(Duration::from_millis(100));
    }
    arm_and_start(&a, "web1");
    let out = check.wait_with_output().unwrap();
    let seen: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)));
    assert_eq!(seen["errors"], serde_json::json!([]), "{seen:#}");
    assert_eq!(seen["external"], serde_json::json!([]), "{seen:#}");
    let states = seen["seen"].as_str().unwrap();
    let running = states.find("RUNNING").expect(states);
    let finished = states.find("FINISHED").expect(states);
    assert!(running < finished, "{states}");
    // The run's system work, as the service's status has it, on the page.
    let status: serde_json::Value = serde_json::from_str(&ctl(&a, "web1", &["status"])).unwrap();
    let work_kwh = status["last_result"]["system_work_kwh"].as_f64().unwrap();
    assert!(work_kwh > 0.1, "{status}");
    let work = format!("{work_kwh:.3} kWh");
    assert!(
        seen["work"].as_str().unwrap().starts_with(&work),
        "`{work}` not in {seen:#}"
    );
    let result = seen["result"].as_str().unwrap();
    assert!(result.contains("FINISHED"), "{result}");
    assert!(result.contains(&work), "{result}");
    // The page runs on the daemon's host: it links the run's report.
    assert!(result.contains("report.html"), "{result}");
    // Mid-run the numbers came from the daemon's view, peer to peer.
    let mid = seen["running"].as_str().unwrap();
    assert!(mid.contains("N·m at"), "{mid}");
    eprintln!(
        "page: JS heap {:.1} MB at RUNNING, {:.1} MB at the end; CPU {:.3} s per s; screenshots {}",
        seen["js_heap_mb"].as_f64().unwrap_or(f64::NAN),
        seen["js_heap_mb_end"].as_f64().unwrap_or(f64::NAN),
        seen["cpu_s_per_s"].as_f64().unwrap_or(f64::NAN),
        dir.display()
    );
}
