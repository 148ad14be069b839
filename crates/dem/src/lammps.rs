//! LAMMPS data files (`atom_style sphere`: id type diameter density x y z,
//! then `Velocities`: id vx vy vz wx wy wz), as `bench/peers/gen.py` writes
//! them, so that users can bring packings from LAMMPS or LIGGGHTS.

use std::fmt::Write as _;

/// One atom of a data file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DataAtom {
    pub id: u64,
    pub kind: u32,
    pub diameter: f64,
    pub density: f64,
    pub x: [f64; 3],
    pub v: [f64; 3],
}

/// A parsed data file.
#[derive(Debug, Clone, PartialEq)]
pub struct DataFile {
    pub lo: [f64; 3],
    pub hi: [f64; 3],
    pub atoms: Vec<DataAtom>,
}

/// Parse a data file; errors name the line.
pub fn parse(text: &str) -> Result<DataFile, String> {
    let mut lo = [0.0; 3];
    let mut hi = [0.0; 3];
    let mut natoms = None;
    let mut atoms: Vec<DataAtom> = Vec::new();
    let mut section = "";
    let mut index = std::collections::HashMap::new();
    let mut lines = std::collections::HashMap::new();
    let mut boxed = [false; 3];
    for (ln, raw) in text.lines().enumerate().skip(1) {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let w: Vec<&str> = line.split_whitespace().collect();
        let bad = |what: &str| format!("line {}: {what}: `{raw}`", ln + 1);
        let num = |s: &str| match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(bad("not a finite number")),
            Err(_) => Err(bad("not a number")),
        };
        match (w.as_slice(), section) {
            ([n, "atoms"], _) => {
                natoms = Some(n.parse::<usize>().map_err(|_| bad("bad atom count"))?)
            }
            ([a, b, ax, _], _) if ax.ends_with("lo") && w[3].ends_with("hi") => {
                let k = match *ax {
                    "xlo" => 0,
                    "ylo" => 1,
                    _ => 2,
                };
                lo[k] = num(a)?;
                hi[k] = num(b)?;
                if hi[k] <= lo[k] {
                    return Err(bad("the box's upper bound must be above its lower bound"));
                }
                boxed[k] = true;
            }
            (["Atoms", ..], _) => {
                // LAMMPS's write_data names the style: `Atoms # atomic`.
                let style = raw.split_once('#').map(|(_, s)| s.trim()).unwrap_or("");
                if !style.is_empty() && style != "sphere" {
                    return Err(format!(
                        "line {}: the Atoms section is atom_style {style}; ductmix reads atom_style sphere (id type diameter density x y z): write the file from a LAMMPS run with `atom_style sphere`",
                        ln + 1
                    ));
                }
                section = "atoms"
            }
            (["Velocities"], _) => section = "velocities",
            (_, "atoms") if w.len() >= 7 => {
                let id = w[0].parse::<u64>().map_err(|_| bad("bad atom id"))?;
                if let Some(first) = lines.insert(id, ln + 1) {
                    return Err(bad(&format!(
                        "atom id {id} appears twice (first at line {first})"
                    )));
                }
                index.insert(id, atoms.len());
                let atom = DataAtom {
                    id,
                    kind: w[1].parse().map_err(|_| bad("bad atom type"))?,
                    diameter: num(w[2])?,
                    density: num(w[3])?,
                    x: [num(w[4])?, num(w[5])?, num(w[6])?],
                    v: [0.0; 3],
                };
                if atom.diameter <= 0.0 || atom.density <= 0.0 {
                    return Err(bad("the diameter and the density must be > 0"));
                }
                atoms.push(atom);
            }
            (_, "velocities") if w.len() >= 4 => {
                let id = w[0].parse::<u64>().map_err(|_| bad("bad atom id"))?;
                let &i = index
                    .get(&id)
                    .ok_or_else(|| bad("velocity of an unknown atom"))?;
                atoms[i].v = [num(w[1])?, num(w[2])?, num(w[3])?];
            }
            (_, "") => {}
            _ => return Err(bad("unexpected line")),
        }
    }
    if atoms.is_empty() {
        return Err(format!(
            "no atoms: {} (a data file needs an `Atoms` section with one line per atom: id type diameter density x y z)",
            if section.is_empty() {
                "no Atoms section"
            } else {
                "the Atoms section is empty"
            }
        ));
    }
    if !(boxed[0] && boxed[1]) {
        return Err("the header gives no box (`xlo xhi` and `ylo yhi` lines)".into());
    }
    if let Some(n) = natoms {
        if n != atoms.len() {
            return Err(format!(
                "header says {n} atoms, the Atoms section has {}",
                atoms.len()
            ));
        }
    }
    Ok(DataFile { lo, hi, atoms })
}

/// Write a data file (full precision, so a round trip is exact).
pub fn write(f: &DataFile, dimension: usize, comment: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{comment}\n");
    let _ = writeln!(s, "{} atoms\n2 atom types\n", f.atoms.len());
    let _ = writeln!(s, "{:.17e} {:.17e} xlo xhi", f.lo[0], f.hi[0]);
    let _ = writeln!(s, "{:.17e} {:.17e} ylo yhi", f.lo[1], f.hi[1]);
    let _ = writeln!(s, "{:.17e} {:.17e} zlo zhi\n", f.lo[2], f.hi[2]);
    let _ = writeln!(s, "Atoms # sphere\n");
    for a in &f.atoms {
        let z = if dimension == 2 { 0.0 } else { a.x[2] };
        let _ = writeln!(
            s,
            "{} {} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e}",
            a.id, a.kind, a.diameter, a.density, a.x[0], a.x[1], z
        );
    }
    let _ = writeln!(s, "\nVelocities\n");
    for a in &f.atoms {
        let vz = if dimension == 2 { 0.0 } else { a.v[2] };
        let _ = writeln!(
            s,
            "{} {:.17e} {:.17e} {:.17e} 0 0 0",
            a.id, a.v[0], a.v[1], vz
        );
    }
    s
}

/// Put the atoms of a LAMMPS data file into the world (species = atom type),
/// after checking that the file describes this world: the header box has
/// the world's lengths, every atom lies inside it, and no two atoms are
/// closer than one radius (coincident or deeply overlapping atoms would be
/// thrown apart by the contact law and blamed on the step).
pub fn load_data<const D: usize>(w: &mut crate::World<D>, data: &DataFile) -> Result<(), String> {
    let r = w.cfg.radius;
    for k in 0..D {
        let (l, lf) = (w.cfg.lengths[k], data.hi[k] - data.lo[k]);
        if (lf - l).abs() > 1e-9 * l {
            return Err(format!(
                "the header box is {lf:e} m along {} (lo {:e}, hi {:e}), the scene's box {l:e} m: the atoms would not fill the scene's box (set domain.length to the file's box)",
                ["x", "y", "z"][k],
                data.lo[k],
                data.hi[k]
            ));
        }
    }
    for a in &data.atoms {
        for k in 0..D {
            if a.x[k] < data.lo[k] || a.x[k] > data.hi[k] {
                return Err(format!(
                    "atom {} is outside the box: {} = {:e} m, the box {:e} .. {:e} m",
                    a.id,
                    ["x", "y", "z"][k],
                    a.x[k],
                    data.lo[k],
                    data.hi[k]
                ));
            }
        }
    }
    // Pairs closer than r, on a hashed grid of cells 2r wide.
    let cell = |x: &[f64; 3]| -> [i64; 3] {
        let mut c = [0i64; 3];
        for k in 0..D {
            c[k] = ((x[k] - data.lo[k]) / (2.0 * r)).floor() as i64;
        }
        c
    };
    let mut grid: std::collections::HashMap<[i64; 3], Vec<usize>> = Default::default();
    for (i, a) in data.atoms.iter().enumerate() {
        grid.entry(cell(&a.x)).or_default().push(i);
    }
    for (i, a) in data.atoms.iter().enumerate() {
        let c = cell(&a.x);
        let span = |k: usize| if k < D { -1..=1 } else { 0..=0 };
        for dx in span(0) {
            for dy in span(1) {
                for dz in span(2) {
                    let Some(list) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else {
                        continue;
                    };
                    for &j in list.iter().filter(|&&j| j > i) {
                        let b = &data.atoms[j];
                        let d2: f64 = (0..D).map(|k| (a.x[k] - b.x[k]).powi(2)).sum();
                        if d2 < r * r {
                            return Err(format!(
                                "atoms {} and {} are {:e} m apart, less than one radius ({r:e} m): coincident or deeply overlapping atoms (the contact law would throw them apart)",
                                a.id,
                                b.id,
                                d2.sqrt()
                            ));
                        }
                    }
                }
            }
        }
    }
    for a in &data.atoms {
        if (0.5 * a.diameter / r - 1.0).abs() > 1e-6 {
            return Err(format!(
                "atom {} has diameter {:e} m; the scene's particles have radius {:e} m",
                a.id, a.diameter, r
            ));
        }
        let mut x = ductmix_core::space::Vect::<D>::zeros();
        let mut v = ductmix_core::space::Vect::<D>::zeros();
        for k in 0..D {
            x[k] = a.x[k] - data.lo[k];
            v[k] = a.v[k];
        }
        w.add_particle(x, v, Some(if a.kind == 2 { 2 } else { 1 }));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const SPHERE: &str = "x\n\n2 atoms\n2 atom types\n\n0 1e-3 xlo xhi\n0 1e-3 ylo yhi\n-1e-5 1e-5 zlo zhi\n\nAtoms # sphere\n\n1 1 2e-5 3000 1e-4 1e-4 0 0 0 0\n2 2 2e-5 3000 3e-4 1e-4 0 0 0 0\n";

    #[test]
    fn another_atom_style_is_refused_by_name() {
        assert_eq!(parse(SPHERE).unwrap().atoms.len(), 2);
        // An atomic file with image flags has 8 columns: its x would be read
        // as a diameter without the style check.
        let atomic = "x\n\n2 atoms\n2 atom types\n\n0 1e-3 xlo xhi\n0 1e-3 ylo yhi\n-1e-5 1e-5 zlo zhi\n\nAtoms # atomic\n\n1 1 1e-4 1e-4 0 0 0 0\n2 2 3e-4 1e-4 0 0 0 0\n";
        let e = parse(atomic).unwrap_err();
        assert!(
            e.contains("atom_style atomic") && e.contains("line 10"),
            "{e}"
        );
    }
}
