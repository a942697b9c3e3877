//! Helpers shared by the integration tests that talk to Debian's OpenVDB.

#![allow(dead_code)]

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

/// The only interpreter with Debian's pyopenvdb (the one first on PATH may not have it).
pub const PYTHON: &str = "/usr/bin/python3";

const DUMP: &str = r#"
import sys, numpy as np, pyopenvdb as vdb
path, name, out = sys.argv[1], sys.argv[2], sys.argv[3]
g = vdb.read(path, name)
ijk, val = [], []
for it in g.iterOnValues():
    lo, hi = it["min"], it["max"]
    if lo != hi:
        raise SystemExit("active tile in %s" % name)
    ijk.append(lo); val.append(it["value"])
np.asarray(ijk, dtype="<i4").reshape(-1, 3).tofile(out + ".ijk")
np.asarray(val, dtype="<f4").tofile(out + ".val")
print(g.gridClass, g.transform.voxelSize()[0], g.background)
"#;

/// Active voxels of grid `name` in `path` as OpenVDB itself reads them, and
/// OpenVDB's `(class, voxel size, background)` line.
pub fn openvdb_active(path: &Path, name: &str) -> (HashMap<[i32; 3], f32>, String) {
    let dir = tempfile::tempdir().unwrap();
    let script = dir.path().join("dump.py");
    std::fs::write(&script, DUMP).unwrap();
    let out = dir.path().join("dump");
    let res = Command::new(PYTHON).arg(&script).arg(path).arg(name).arg(&out).output().expect("running /usr/bin/python3 (Debian's, with python3-openvdb)");
    assert!(res.status.success(), "pyopenvdb failed on {}: {}", path.display(), String::from_utf8_lossy(&res.stderr));
    let ijk = std::fs::read(out.with_extension("ijk")).unwrap();
    let val = std::fs::read(out.with_extension("val")).unwrap();
    let ijk: Vec<i32> = ijk.chunks_exact(4).map(|b| i32::from_le_bytes(b.try_into().unwrap())).collect();
    let val: Vec<f32> = val.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
    let map = ijk.chunks_exact(3).zip(val).map(|(c, v)| ([c[0], c[1], c[2]], v)).collect();
    (map, String::from_utf8_lossy(&res.stdout).trim().to_string())
}
