//! The layering rules, checked on `cargo metadata`:
//! - the light crates never pull in the heavy native dependencies, so a user can take
//!   `uw-ekf`, `uw-grid`, `uw-plan`, `uw-traj` or `uw-ros` from crates.io without ONNX Runtime or OpenCV
//!   on the machine;
//! - stage crates meet only through `uw-core`: none depends (normally) on another workspace
//!   crate, so each can be swapped, versioned and tested alone (dev-dependencies on the
//!   simulator and the trajectory metrics are allowed);
//! - every crate's `rust-version` is at least that of each of its normal dependencies (all
//!   features), so the stated minimum is not contradicted by the graph. Only the installed
//!   toolchain can build here; clippy's `incompatible_msrv` covers the standard library.

use std::collections::{HashMap, VecDeque};
use std::path::Path;
use std::process::Command;

use anyhow::{Context, Result, bail};
use serde_json::Value;

/// Crates that must stay light.
pub const GUARDED: &[&str] = &[
    "uw-core", "uw-ekf", "uw-grid", "uw-plan", "uw-traj", "uw-ros", "uw-zenoh",
];
/// Packages they must not reach through normal dependencies.
pub const FORBIDDEN: &[&str] = &["ort", "ort-sys", "opencv", "opencv-binding-generator"];

/// The stage crates, each behind a `uw-core` trait.
pub const STAGES: &[&str] = &["uw-detect", "uw-slam", "uw-ekf", "uw-grid", "uw-plan"];
/// The one workspace crate a stage may depend on.
pub const SHARED: &str = "uw-core";

/// Runs `cargo metadata` (all features, so an optional dependency cannot hide) and fails with the
/// offending dependency chains.
pub fn check_workspace(root: &Path) -> Result<()> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--all-features"])
        .current_dir(root)
        .output()
        .context("could not run cargo metadata")?;
    if !out.status.success() {
        bail!(
            "cargo metadata failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let metadata: Value = serde_json::from_slice(&out.stdout).context("cargo metadata output")?;
    let mut found = violations(&metadata, GUARDED, FORBIDDEN)?;
    found.extend(stage_violations(&metadata, STAGES, SHARED)?);
    found.extend(rust_version_violations(&metadata)?);
    if !found.is_empty() {
        bail!("layering violated:\n  {}", found.join("\n  "));
    }
    eprintln!(
        "layering: {} depend on none of {}; {} depend on no workspace crate but {SHARED}",
        GUARDED.join(", "),
        FORBIDDEN.join(", "),
        STAGES.join(", ")
    );
    eprintln!("rust-version: no crate needs a newer Rust than it states (normal dependencies)");
    Ok(())
}

/// The direct normal dependencies of each stage crate on a workspace member other than
/// `shared`, as `stage -> member (a stage crate meets others only through shared)`.
pub fn stage_violations(metadata: &Value, stages: &[&str], shared: &str) -> Result<Vec<String>> {
    let members: Vec<&str> = metadata["workspace_members"]
        .as_array()
        .context("metadata without workspace_members")?
        .iter()
        .filter_map(Value::as_str)
        .collect();
    let (name_of, normal_deps) = graph(metadata)?;
    let mut found = Vec::new();
    for &stage_id in members
        .iter()
        .filter(|id| name_of.get(*id).is_some_and(|n| stages.contains(n)))
    {
        for dep in normal_deps
            .get(stage_id)
            .map(Vec::as_slice)
            .unwrap_or_default()
        {
            let dep_name = name_of.get(dep).copied().unwrap_or_default();
            if members.contains(dep) && dep_name != shared {
                found.push(format!(
                    "{} -> {dep_name} (a stage crate meets the others only through {shared})",
                    name_of[stage_id]
                ));
            }
        }
    }
    found.sort();
    Ok(found)
}

/// `"1.85"` or `"1.85.0"` as comparable numbers.
fn parse_rust_version(text: &str) -> Option<(u32, u32, u32)> {
    let mut parts = text.split('.').map(str::parse::<u32>);
    let major = parts.next()?.ok()?;
    let minor = parts.next().unwrap_or(Ok(0)).ok()?;
    let patch = parts.next().unwrap_or(Ok(0)).ok()?;
    Some((major, minor, patch))
}

/// Workspace crates whose `rust-version` is below one of their normal dependencies' (direct or
/// not), as `crate (rust-version a) -> dependency needs b`, the most demanding dependency each.
pub fn rust_version_violations(metadata: &Value) -> Result<Vec<String>> {
    let packages = metadata["packages"]
        .as_array()
        .context("metadata without packages")?;
    let version_of: HashMap<&str, (&str, (u32, u32, u32))> = packages
        .iter()
        .filter_map(|p| {
            let text = p["rust_version"].as_str()?;
            Some((p["id"].as_str()?, (text, parse_rust_version(text)?)))
        })
        .collect();
    let members = metadata["workspace_members"]
        .as_array()
        .context("metadata without workspace_members")?;
    let (name_of, normal_deps) = graph(metadata)?;
    let mut found = Vec::new();
    for member in members.iter().filter_map(Value::as_str) {
        let Some(&(claimed_text, claimed)) = version_of.get(member) else {
            found.push(format!("{} has no rust-version", name_of[member]));
            continue;
        };
        let mut seen = std::collections::HashSet::from([member]);
        let mut queue = VecDeque::from([member]);
        let mut worst: Option<(&str, &str, (u32, u32, u32))> = None;
        while let Some(id) = queue.pop_front() {
            for &dep in normal_deps.get(id).map(Vec::as_slice).unwrap_or_default() {
                if !seen.insert(dep) {
                    continue;
                }
                queue.push_back(dep);
                if let Some(&(text, needed)) = version_of.get(dep)
                    && worst.is_none_or(|(_, _, w)| needed > w)
                {
                    worst = Some((name_of[dep], text, needed));
                }
            }
        }
        if let Some((dep, text, needed)) = worst
            && needed > claimed
        {
            found.push(format!(
                "{} (rust-version {claimed_text}) -> {dep} needs {text}",
                name_of[member]
            ));
        }
    }
    found.sort();
    Ok(found)
}

/// Package names by id, and each package's normal (not dev or build) dependencies.
type Graph<'a> = (HashMap<&'a str, &'a str>, HashMap<&'a str, Vec<&'a str>>);

fn graph(metadata: &Value) -> Result<Graph<'_>> {
    let packages = metadata["packages"]
        .as_array()
        .context("metadata without packages")?;
    let name_of: HashMap<&str, &str> = packages
        .iter()
        .filter_map(|p| Some((p["id"].as_str()?, p["name"].as_str()?)))
        .collect();
    let nodes = metadata["resolve"]["nodes"]
        .as_array()
        .context("metadata without resolve")?;
    let mut normal_deps: HashMap<&str, Vec<&str>> = HashMap::new();
    for node in nodes {
        let id = node["id"].as_str().context("node without id")?;
        let deps = node["deps"]
            .as_array()
            .map(Vec::as_slice)
            .unwrap_or_default();
        let normal = deps.iter().filter(|d| {
            d["dep_kinds"]
                .as_array()
                .is_some_and(|kinds| kinds.iter().any(|k| k["kind"].is_null()))
        });
        normal_deps.insert(id, normal.filter_map(|d| d["pkg"].as_str()).collect());
    }
    Ok((name_of, normal_deps))
}

/// Every chain of normal dependencies from a guarded crate to a forbidden package, as
/// `a -> b -> c`.
pub fn violations(metadata: &Value, guarded: &[&str], forbidden: &[&str]) -> Result<Vec<String>> {
    let (name_of, normal_deps) = graph(metadata)?;
    let mut found = Vec::new();
    for start in name_of
        .iter()
        .filter(|(_, n)| guarded.contains(n))
        .map(|(id, _)| *id)
    {
        // Breadth-first with parents, so the report shows the shortest chain.
        let mut parent: HashMap<&str, &str> = HashMap::new();
        let mut queue = VecDeque::from([start]);
        parent.insert(start, start);
        while let Some(id) = queue.pop_front() {
            if forbidden.contains(&name_of.get(id).copied().unwrap_or_default()) {
                let mut chain = vec![id];
                let mut at = id;
                while at != start {
                    at = parent[at];
                    chain.push(at);
                }
                let names: Vec<&str> = chain.iter().rev().map(|i| name_of[i]).collect();
                found.push(names.join(" -> "));
                continue;
            }
            for dep in normal_deps.get(id).map(Vec::as_slice).unwrap_or_default() {
                if !parent.contains_key(dep) {
                    parent.insert(dep, id);
                    queue.push_back(dep);
                }
            }
        }
    }
    found.sort();
    Ok(found)
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;

    fn dep(pkg: &str, kind: Option<&str>) -> Value {
        json!({ "name": pkg, "pkg": pkg, "dep_kinds": [{ "kind": kind, "target": null }] })
    }

    fn metadata(edges: &[(&str, Vec<Value>)]) -> Value {
        let packages: Vec<Value> = edges
            .iter()
            .map(|(id, _)| json!({ "id": id, "name": id }))
            .collect();
        let nodes: Vec<Value> = edges
            .iter()
            .map(|(id, deps)| json!({ "id": id, "deps": deps }))
            .collect();
        let members: Vec<&str> = edges.iter().map(|(id, _)| *id).collect();
        json!({ "packages": packages, "workspace_members": members, "resolve": { "nodes": nodes } })
    }

    #[test]
    fn reports_transitive_forbidden_dependency() -> Result<()> {
        let m = metadata(&[
            ("uw-plan", vec![dep("uw-core", None), dep("helper", None)]),
            ("uw-core", vec![]),
            ("helper", vec![dep("ort", None)]),
            ("ort", vec![]),
        ]);
        assert_eq!(
            violations(&m, GUARDED, FORBIDDEN)?,
            vec!["uw-plan -> helper -> ort"]
        );
        Ok(())
    }

    #[test]
    fn a_dependency_needing_newer_rust_is_reported() -> Result<()> {
        let mut m = metadata(&[
            (
                "uw-core",
                vec![dep("helper", None), dep("bench", Some("dev"))],
            ),
            ("helper", vec![dep("deep", None)]),
            ("deep", vec![]),
            ("bench", vec![]),
        ]);
        let versions = [
            ("uw-core", "1.85"),
            ("helper", "1.80.0"),
            ("deep", "1.88"),
            ("bench", "1.99"),
        ];
        for (package, (_, version)) in m["packages"]
            .as_array_mut()
            .context("packages")?
            .iter_mut()
            .zip(versions)
        {
            package["rust_version"] = json!(version);
        }
        m["workspace_members"] = json!(["uw-core"]);
        assert_eq!(
            rust_version_violations(&m)?,
            vec!["uw-core (rust-version 1.85) -> deep needs 1.88"]
        );
        m["packages"][0]["rust_version"] = json!("1.88.0");
        assert!(rust_version_violations(&m)?.is_empty());
        Ok(())
    }

    #[test]
    fn dev_dependencies_are_allowed() -> Result<()> {
        let m = metadata(&[
            ("uw-ekf", vec![dep("opencv", Some("dev"))]),
            ("opencv", vec![]),
        ]);
        assert!(violations(&m, GUARDED, FORBIDDEN)?.is_empty());
        Ok(())
    }

    #[test]
    fn a_stage_reaching_another_stage_is_reported_once() -> Result<()> {
        let m = metadata(&[
            ("uw-grid", vec![dep("uw-core", None), dep("uw-plan", None)]),
            ("uw-plan", vec![dep("uw-core", None)]),
            (
                "uw-slam",
                vec![dep("uw-sim", Some("dev")), dep("uw-core", None)],
            ),
            ("uw-sim", vec![dep("uw-core", None)]),
            ("uw-core", vec![]),
        ]);
        assert_eq!(
            stage_violations(&m, STAGES, SHARED)?,
            vec!["uw-grid -> uw-plan (a stage crate meets the others only through uw-core)"]
        );
        Ok(())
    }

    #[test]
    fn this_workspace_is_layered() -> Result<()> {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        check_workspace(&root)
    }
}
