//! Records the git commit the kernel was built from, for run.json and the
//! report: `<commit>-dirty` when tracked files differed from it (a study
//! run from a tree with uncommitted changes says so).
fn main() {
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let commit = git(&["rev-parse", "--short=12", "HEAD"]).unwrap_or_else(|| "unknown".into());
    let dirty =
        git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
    let stamp = if dirty && commit != "unknown" {
        format!("{commit}-dirty")
    } else {
        commit
    };
    println!("cargo:rustc-env=GRANSTEP_GIT_COMMIT={stamp}");
    println!("cargo:rerun-if-changed=../../.git/HEAD");
    println!("cargo:rerun-if-changed=../../.git/refs/heads");
    println!("cargo:rerun-if-changed=../../.git/index");
    // The sources whose edits make the tree dirty (directories are scanned).
    for dir in ["src", "../pybridge/src", "../../python/granstep"] {
        println!("cargo:rerun-if-changed={dir}");
    }
}
