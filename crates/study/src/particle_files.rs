//! Particle files for other tools: VTK XML PolyData (`.vtp`, binary, one
//! vertex cell per particle) with a `.pvd` collection so that ParaView
//! plays a run, and LAMMPS `dump custom` text files (`.lammpstrj`) that OVITO
//! reads as a sequence. Every file is written atomically.

use crate::error::StudyResult;
use ductmix_core::output::write_atomic;
use ductmix_dem::World;
use std::fmt::Write as _;
use std::path::Path;

/// The box particles of one moment, dimension-free (z = 0 in 2D): what
/// every particle file holds.
#[derive(Debug, Clone, Default)]
pub struct ParticleRows {
    pub id: Vec<u64>,
    pub species: Vec<u8>,
    /// Position [m].
    pub x: Vec<[f64; 3]>,
    /// Velocity [m/s].
    pub v: Vec<[f64; 3]>,
    /// Fluid velocity seen (mean flow + tracer fluctuation) [m/s].
    pub seen: Vec<[f64; 3]>,
    /// Particles touched now.
    pub contacts: Vec<u32>,
    /// Particle radius [m] (the scene's; the mean of a size spread).
    pub radius: f64,
    /// Each particle's radius [m].
    pub radii: Vec<f64>,
    /// Particle density [kg/m³].
    pub density: f64,
    /// Simulated time [s] and step.
    pub time: f64,
    pub step: u64,
    /// Box lengths [m] (Lz = 0 in 2D) and the dimension.
    pub lengths: [f64; 3],
    pub dimension: usize,
}

fn three<const D: usize>(v: &ductmix_core::space::Vect<D>) -> [f64; 3] {
    std::array::from_fn(|k| if k < D { v[k] } else { 0.0 })
}

impl ParticleRows {
    /// The box particles of `w` (reads the state only).
    pub fn of_world<const D: usize>(w: &World<D>, density: f64) -> Self {
        let recs = w.particle_records();
        Self {
            id: recs.iter().map(|r| r.id).collect(),
            species: recs.iter().map(|r| r.species).collect(),
            x: recs.iter().map(|r| three(&r.x)).collect(),
            v: recs.iter().map(|r| three(&r.v)).collect(),
            seen: recs.iter().map(|r| three(&r.seen)).collect(),
            contacts: recs.iter().map(|r| r.contacts).collect(),
            radius: w.cfg.radius,
            radii: recs.iter().map(|r| r.radius).collect(),
            density,
            time: w.time,
            step: w.step,
            lengths: std::array::from_fn(|k| if k < D { w.cfg.lengths[k] } else { 0.0 }),
            dimension: D,
        }
    }

    pub fn len(&self) -> usize {
        self.id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }
}

/// One appended block of a `.vtp`: its XML declaration and its bytes.
struct Block {
    xml: String,
    bytes: Vec<u8>,
}

fn block(kind: &str, name: &str, comps: usize, bytes: Vec<u8>) -> Block {
    Block {
        xml: format!(
            "<DataArray type=\"{kind}\" Name=\"{name}\" NumberOfComponents=\"{comps}\" format=\"appended\" offset=\"{{OFFSET}}\"/>"
        ),
        bytes,
    }
}

fn f64s(v: impl Iterator<Item = f64>) -> Vec<u8> {
    v.flat_map(|x| x.to_le_bytes()).collect()
}

fn i64s(v: impl Iterator<Item = i64>) -> Vec<u8> {
    v.flat_map(|x| x.to_le_bytes()).collect()
}

fn i32s(v: impl Iterator<Item = i32>) -> Vec<u8> {
    v.flat_map(|x| x.to_le_bytes()).collect()
}

/// The `.vtp` of `rows`: points with one vertex cell each (ParaView's
/// default view draws them), point data id, species, radius, velocity, seen
/// fluid velocity and contacts, the time as field data; binary data appended
/// raw (little endian, UInt64 block headers).
pub fn vtp_bytes(rows: &ParticleRows) -> Vec<u8> {
    let n = rows.len();
    let vec3 = |v: &[[f64; 3]]| f64s(v.iter().flat_map(|p| p.iter().copied()));
    let point_data = vec![
        block("Int64", "id", 1, i64s(rows.id.iter().map(|&i| i as i64))),
        block(
            "Int32",
            "species",
            1,
            i32s(rows.species.iter().map(|&s| s as i32)),
        ),
        block("Float64", "radius", 1, f64s(rows.radii.iter().copied())),
        block("Float64", "velocity", 3, vec3(&rows.v)),
        block("Float64", "seen_fluid_velocity", 3, vec3(&rows.seen)),
        block(
            "Int32",
            "contacts",
            1,
            i32s(rows.contacts.iter().map(|&c| c as i32)),
        ),
    ];
    let points = block("Float64", "Points", 3, vec3(&rows.x));
    let conn = block("Int64", "connectivity", 1, i64s(0..n as i64));
    let offs = block("Int64", "offsets", 1, i64s(1..=n as i64));
    let mut offset = 0usize;
    let mut place = |b: &Block| -> String {
        let s = b.xml.replace("{OFFSET}", &offset.to_string());
        offset += 8 + b.bytes.len();
        s
    };
    let mut x = String::new();
    let _ = writeln!(x, "<?xml version=\"1.0\"?>");
    let _ = writeln!(
        x,
        "<VTKFile type=\"PolyData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">"
    );
    let _ = writeln!(x, "  <PolyData>");
    let _ = writeln!(
        x,
        "    <FieldData>\n      <DataArray type=\"Float64\" Name=\"TimeValue\" NumberOfTuples=\"1\" format=\"ascii\">{:.17e}</DataArray>\n      <DataArray type=\"Int64\" Name=\"step\" NumberOfTuples=\"1\" format=\"ascii\">{}</DataArray>\n    </FieldData>",
        rows.time, rows.step
    );
    let _ = writeln!(
        x,
        "    <Piece NumberOfPoints=\"{n}\" NumberOfVerts=\"{n}\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"0\">"
    );
    let _ = writeln!(
        x,
        "      <PointData Scalars=\"species\" Vectors=\"velocity\">"
    );
    for b in &point_data {
        let _ = writeln!(x, "        {}", place(b));
    }
    let _ = writeln!(x, "      </PointData>");
    let _ = writeln!(
        x,
        "      <Points>\n        {}\n      </Points>",
        place(&points)
    );
    let _ = writeln!(
        x,
        "      <Verts>\n        {}\n        {}\n      </Verts>",
        place(&conn),
        place(&offs)
    );
    let _ = writeln!(x, "    </Piece>\n  </PolyData>");
    let _ = write!(x, "  <AppendedData encoding=\"raw\">\n   _");
    let mut bytes = x.into_bytes();
    for b in point_data.iter().chain([&points, &conn, &offs].into_iter()) {
        bytes.extend((b.bytes.len() as u64).to_le_bytes());
        bytes.extend(&b.bytes);
    }
    bytes.extend(b"\n  </AppendedData>\n</VTKFile>\n");
    bytes
}

/// Write `rows` as `DIR/particles_STEM.vtp` and rewrite `DIR/particles.pvd`
/// listing every `particles_*.vtp` of DIR in time order (read back from
/// their own TimeValue, so that a resumed run's collection is whole).
pub fn write_vtp(dir: &Path, stem: &str, rows: &ParticleRows) -> StudyResult<()> {
    write_atomic(&dir.join(format!("particles_{stem}.vtp")), &vtp_bytes(rows))?;
    write_pvd(dir)
}

/// The time written in a `.vtp`'s header.
fn vtp_time(path: &Path) -> Option<f64> {
    use std::io::Read;
    let mut head = vec![0u8; 2048];
    let n = std::fs::File::open(path).ok()?.read(&mut head).ok()?;
    let text = String::from_utf8_lossy(&head[..n]);
    let i = text.find("Name=\"TimeValue\"")?;
    let rest = &text[i..];
    let a = rest.find('>')? + 1;
    let b = rest[a..].find('<')? + a;
    rest[a..b].trim().parse().ok()
}

/// Rewrite `DIR/particles.pvd` from the `particles_*.vtp` files in DIR.
pub fn write_pvd(dir: &Path) -> StudyResult<()> {
    let mut sets: Vec<(f64, String)> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_str()?.to_string();
            (name.starts_with("particles_") && name.ends_with(".vtp"))
                .then(|| Some((vtp_time(&e.path())?, name)))?
        })
        .collect();
    sets.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut x = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\" byte_order=\"LittleEndian\">\n  <Collection>\n",
    );
    for (t, f) in &sets {
        let _ = writeln!(
            x,
            "    <DataSet timestep=\"{t:.17e}\" group=\"\" part=\"0\" file=\"{f}\"/>"
        );
    }
    x.push_str("  </Collection>\n</VTKFile>\n");
    write_atomic(&dir.join("particles.pvd"), x.as_bytes())?;
    Ok(())
}

/// The LAMMPS `dump custom` text of `rows` (`id type x y z vx vy vz
/// radius`, the box as LAMMPS writes it: `pp` on periodic axes is not
/// known here, so the bounds are written `ff`, which OVITO reads as a
/// closed cell).
pub fn lammps_dump(rows: &ParticleRows) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "ITEM: TIMESTEP\n{}", rows.step);
    let _ = writeln!(s, "ITEM: NUMBER OF ATOMS\n{}", rows.len());
    let lz = if rows.dimension == 2 {
        // LAMMPS's 2D boxes have a z extent about z = 0.
        (-0.5 * rows.radius, 0.5 * rows.radius)
    } else {
        (0.0, rows.lengths[2])
    };
    let _ = writeln!(
        s,
        "ITEM: BOX BOUNDS ff ff ff\n0 {:.17e}\n0 {:.17e}\n{:.17e} {:.17e}",
        rows.lengths[0], rows.lengths[1], lz.0, lz.1
    );
    let _ = writeln!(s, "ITEM: ATOMS id type x y z vx vy vz radius");
    for i in 0..rows.len() {
        let (x, v) = (rows.x[i], rows.v[i]);
        let _ = writeln!(
            s,
            "{} {} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e}",
            rows.id[i], rows.species[i], x[0], x[1], x[2], v[0], v[1], v[2], rows.radii[i]
        );
    }
    s
}

/// Write `rows` as `DIR/particles_STEM.lammpstrj`.
pub fn write_lammps_dump(dir: &Path, stem: &str, rows: &ParticleRows) -> StudyResult<()> {
    write_atomic(
        &dir.join(format!("particles_{stem}.lammpstrj")),
        lammps_dump(rows).as_bytes(),
    )?;
    Ok(())
}

/// `rows` as a LAMMPS data file (`atom_style sphere`: id type diameter
/// density x y z, then Velocities), which LAMMPS's `read_data` and
/// ductmix's `initial = "lammps-data"` read. The density is the material
/// density: LAMMPS computes the mass of a sphere from it, in 2D too (unless
/// told `set density/disc`), which is ductmix's 2D convention as well (disks
/// carry the mass of the sphere of their radius). A 2D box gets z bounds
/// about z = 0, as LAMMPS requires.
pub fn lammps_data(rows: &ParticleRows, comment: &str) -> String {
    let (zlo, zhi) = if rows.dimension == 2 {
        (-rows.radius, rows.radius)
    } else {
        (0.0, rows.lengths[2])
    };
    let f = ductmix_dem::lammps::DataFile {
        lo: [0.0, 0.0, zlo],
        hi: [rows.lengths[0], rows.lengths[1], zhi],
        atoms: (0..rows.len())
            .map(|i| ductmix_dem::lammps::DataAtom {
                id: rows.id[i] + 1,
                kind: rows.species[i] as u32,
                diameter: 2.0 * rows.radii[i],
                density: rows.density,
                x: rows.x[i],
                v: rows.v[i],
            })
            .collect(),
    };
    ductmix_dem::lammps::write(&f, rows.dimension, comment)
}

/// Write `rows` as the LAMMPS data file `DIR/NAME`.
pub fn write_lammps_data(dir: &Path, name: &str, rows: &ParticleRows) -> StudyResult<()> {
    let comment = format!(
        "ductmix {} state at step {}, t = {:.17e} s ({}D, atom_style sphere)",
        ductmix_core::VERSION,
        rows.step,
        rows.time,
        rows.dimension
    );
    write_atomic(&dir.join(name), lammps_data(rows, &comment).as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows() -> ParticleRows {
        ParticleRows {
            id: vec![7, 9, 11],
            species: vec![1, 2, 1],
            x: vec![[1e-3, 2e-4, 0.0], [2e-3, 1e-4, 0.0], [3e-3, 5e-4, 0.0]],
            v: vec![[1.0, 0.0, 0.0], [0.5, -0.1, 0.0], [0.9, 0.2, 0.0]],
            seen: vec![[1.1, 0.0, 0.0]; 3],
            contacts: vec![1, 1, 0],
            radius: 1e-5,
            radii: vec![1e-5; 3],
            density: 3000.0,
            time: 1.25e-3,
            step: 321,
            lengths: [0.01, 0.002, 0.0],
            dimension: 2,
        }
    }

    #[test]
    fn the_vtp_blocks_sit_at_their_declared_offsets() {
        let b = vtp_bytes(&rows());
        let text = String::from_utf8_lossy(&b);
        let start = text.find("<AppendedData encoding=\"raw\">").unwrap();
        let data = start + b[start..].iter().position(|&c| c == b'_').unwrap() + 1;
        // Every declared array: its header says its size, its values are ours.
        let decl: Vec<(String, usize)> = text
            .split("<DataArray ")
            .skip(1)
            .filter(|d| d.contains("format=\"appended\""))
            .map(|d| {
                let name = d
                    .split("Name=\"")
                    .nth(1)
                    .unwrap()
                    .split('"')
                    .next()
                    .unwrap();
                let off = d
                    .split("offset=\"")
                    .nth(1)
                    .unwrap()
                    .split('"')
                    .next()
                    .unwrap();
                (name.to_string(), off.parse().unwrap())
            })
            .collect();
        assert_eq!(decl.len(), 9);
        let at = |name: &str| {
            let off = decl.iter().find(|d| d.0 == name).unwrap().1;
            let len =
                u64::from_le_bytes(b[data + off..data + off + 8].try_into().unwrap()) as usize;
            &b[data + off + 8..data + off + 8 + len]
        };
        let f = |s: &[u8]| -> Vec<f64> {
            s.chunks(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                .collect()
        };
        let i = |s: &[u8]| -> Vec<i64> {
            s.chunks(8)
                .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
                .collect()
        };
        assert_eq!(i(at("id")), [7, 9, 11]);
        assert_eq!(f(at("Points"))[3..6], [2e-3, 1e-4, 0.0]);
        assert_eq!(i(at("connectivity")), [0, 1, 2]);
        assert_eq!(i(at("offsets")), [1, 2, 3]);
        assert_eq!(f(at("velocity"))[4], -0.1);
        assert!(text.ends_with("</VTKFile>\n"));
    }

    #[test]
    fn the_data_file_reads_back_exactly() {
        let r = rows();
        let text = lammps_data(&r, "test");
        let f = ductmix_dem::lammps::parse(&text).unwrap();
        assert_eq!(f.atoms.len(), 3);
        for (i, a) in f.atoms.iter().enumerate() {
            assert_eq!(a.x, r.x[i]);
            assert_eq!(a.v, r.v[i]);
            assert_eq!(a.kind, r.species[i] as u32);
            assert_eq!(a.diameter, 2e-5);
        }
        assert!(f.lo[2] < 0.0 && f.hi[2] > 0.0, "2D z bounds straddle 0");
    }

    #[test]
    fn the_dump_has_a_line_per_atom_in_lammps_columns() {
        let d = lammps_dump(&rows());
        let lines: Vec<&str> = d.lines().collect();
        assert_eq!(lines[1], "321");
        assert_eq!(lines[3], "3");
        assert_eq!(lines[8], "ITEM: ATOMS id type x y z vx vy vz radius");
        assert_eq!(lines.len(), 9 + 3);
        let w: Vec<f64> = lines[10].split(' ').map(|v| v.parse().unwrap()).collect();
        assert_eq!(w, [9.0, 2.0, 2e-3, 1e-4, 0.0, 0.5, -0.1, 0.0, 1e-5]);
    }
}
