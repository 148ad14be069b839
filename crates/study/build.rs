//! Records the git revision of ductmix's own source at build time (the
//! manifest's `git_revision`), not of whatever repository a user runs in.

use std::process::Command;

fn git(dir: &str, args: &[&str]) -> Option<String> {
    let o = Command::new("git")
        .args(args)
        .current_dir(dir)
        .output()
        .ok()?;
    o.status
        .success()
        .then(|| String::from_utf8_lossy(&o.stdout).trim().to_string())
}

fn main() {
    let dir = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into());
    if let Some(rev) = git(&dir, &["rev-parse", "--short=12", "HEAD"]) {
        println!("cargo:rustc-env=DUCTMIX_GIT_REVISION={rev}");
    }
    // Built again when HEAD moves (a commit, a checkout).
    if let Some(g) = git(&dir, &["rev-parse", "--absolute-git-dir"]) {
        println!("cargo:rerun-if-changed={g}/HEAD");
        println!("cargo:rerun-if-changed={g}/logs/HEAD");
    }
    println!("cargo:rerun-if-changed=build.rs");
}
