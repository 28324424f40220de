//! Build facts for the manifest of every run (`ptbd::integrity`): the git commit of the sources
//! (with `-dirty` when tracked files differ from it) and the build profile. A build outside a
//! git checkout says `unknown`; `PTBD_COMMIT` in the environment names the commit instead (a
//! source tarball's packager).

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

fn main() {
    println!("cargo:rerun-if-env-changed=PTBD_COMMIT");
    // The sources of every crate linked into ptbd (an edit), and git's HEAD and its branch (a
    // new commit). Not git's index: `git status` (here too) rewrites it when it refreshes file
    // times, which rebuilt ptbd and every test above it after each test run.
    for dir in [
        "src",
        "core/src",
        "config/src",
        "record/src",
        "report/src",
        "rt/src",
        "../protocol",
        "../bed-sim",
    ] {
        println!("cargo:rerun-if-changed={dir}");
    }
    if let Some(p) = git(&["rev-parse", "--git-path", "HEAD"]) {
        println!("cargo:rerun-if-changed={p}");
    }
    if let Some(r) =
        git(&["symbolic-ref", "-q", "HEAD"]).and_then(|r| git(&["rev-parse", "--git-path", &r]))
    {
        println!("cargo:rerun-if-changed={r}");
    }
    let commit =
        std::env::var("PTBD_COMMIT")
            .ok()
            .unwrap_or_else(|| match git(&["rev-parse", "HEAD"]) {
                Some(head) => {
                    let dirty = git(&["status", "--porcelain", "--untracked-files=no"])
                        .is_some_and(|s| !s.is_empty());
                    if dirty {
                        format!("{head}-dirty")
                    } else {
                        head
                    }
                }
                None => "unknown".to_owned(),
            });
    println!("cargo:rustc-env=PTBD_COMMIT={commit}");
    let profile = std::env::var("PROFILE").unwrap_or_else(|_| "unknown".into());
    println!("cargo:rustc-env=PTBD_BUILD_PROFILE={profile}");
}
