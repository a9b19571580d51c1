use std::collections::HashSet;
use std::io::Cursor;
use std::time::Instant;

use surgforge_mesh::export::MeshFormat;

struct Out {
    verts: Vec<[f64; 3]>,
    tris: Vec<[u32; 3]>,
    note: String,
}

type R = Result<Out, String>;

fn fan(poly: &[u32], tris: &mut Vec<[u32; 3]>) {
    for i in 1..poly.len().saturating_sub(1) {
        tris.push([poly[0], poly[i], poly[i + 1]]);
    }
}

fn ours(b: &[u8], f: MeshFormat) -> R {
    let m = surgforge_mesh::import::decode(b, f).map_err(|e| e.to_string())?;
    Ok(Out { verts: m.vertices, tris: m.triangles, note: String::new() })
}

fn stl_io(b: &[u8]) -> R {
    let m = stl_io::read_stl(&mut Cursor::new(b)).map_err(|e| e.to_string())?;
    let verts = m.vertices.iter().map(|v| v.0.map(f64::from)).collect();
    let tris = m.faces.iter().map(|t| t.vertices.map(|i| i as u32)).collect();
    Ok(Out { verts, tris, note: String::new() })
}

fn tobj_(b: &[u8], ignore_lines: bool, single_index: bool) -> R {
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index,
        ignore_points: ignore_lines,
        ignore_lines,
        ..Default::default()
    };
    let (models, _mats) = tobj::load_obj_buf(&mut Cursor::new(b), &opts, |_| Err(tobj::LoadError::OpenFileFailed))
        .map_err(|e| format!("{e:?}: {e}"))?;
    let mut verts = Vec::new();
    let mut tris = Vec::new();
    for m in &models {
        let off = verts.len() as u32;
        verts.extend(m.mesh.positions.chunks_exact(3).map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]));
        tris.extend(m.mesh.indices.chunks_exact(3).map(|t| [t[0] + off, t[1] + off, t[2] + off]));
    }
    Ok(Out { verts, tris, note: format!("{} models", models.len()) })
}

fn plyrs(b: &[u8]) -> R {
    use ply_rs::ply::Property as P;
    let p = ply_rs::parser::Parser::<ply_rs::ply::DefaultElement>::new();
    let ply = p.read_ply(&mut Cursor::new(b)).map_err(|e| e.to_string())?;
    let num = |p: Option<&P>| -> Result<f64, String> {
        Ok(match p {
            Some(P::Float(x)) => *x as f64,
            Some(P::Double(x)) => *x,
            other => return Err(format!("coordinate {other:?}")),
        })
    };
    let vs = ply.payload.get("vertex").ok_or("no vertex element")?;
    let mut verts = Vec::with_capacity(vs.len());
    for v in vs {
        verts.push([num(v.get("x"))?, num(v.get("y"))?, num(v.get("z"))?]);
    }
    let fs = ply.payload.get("face").ok_or("no face element")?;
    let mut tris = Vec::with_capacity(fs.len());
    let mut poly = Vec::new();
    for f in fs {
        poly.clear();
        match f.get("vertex_indices").or_else(|| f.get("vertex_index")) {
            Some(P::ListInt(l)) => poly.extend(l.iter().map(|&i| i as u32)),
            Some(P::ListUInt(l)) => poly.extend(l.iter().copied()),
            other => return Err(format!("face list {other:?}")),
        }
        fan(&poly, &mut tris);
    }
    let other: Vec<String> = ply.payload.iter().map(|(k, v)| format!("{k}:{}", v.len())).collect();
    Ok(Out { verts, tris, note: format!("elements {}", other.join(",")) })
}

fn stats(o: &Out) -> String {
    let w: HashSet<[u64; 3]> = o.verts.iter().map(|p| p.map(|c| (c + 0.0).to_bits())).collect();
    let mut vol = 0.0f64;
    for t in &o.tris {
        let [a, b, c] = t.map(|i| o.verts[i as usize]);
        vol += a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0]) + a[2] * (b[0] * c[1] - b[1] * c[0]);
    }
    vol /= 6.0;
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in &o.verts {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    format!(
        "\"verts\":{},\"tris\":{},\"welded\":{},\"volume\":{:e},\"bounds\":[[{},{},{}],[{},{},{}]],\"note\":{:?}",
        o.verts.len(), o.tris.len(), w.len(), vol, lo[0], lo[1], lo[2], hi[0], hi[1], hi[2], o.note
    )
}

fn main() {
    let dir = std::env::var("DIR").unwrap_or("/dev/shm/meshcmp".into()); let dir = dir.as_str();
    let reps: usize = std::env::var("REPS").ok().and_then(|s| s.parse().ok()).unwrap_or(5);
    let only: Vec<String> = std::env::args().skip(1).collect();
    let mut names: Vec<String> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    names.sort();
    for name in names {
        if !only.is_empty() && !only.iter().any(|o| name.contains(o.as_str())) {
            continue;
        }
        let bytes = std::fs::read(format!("{dir}/{name}")).unwrap();
        let ext = name.rsplit('.').next().unwrap();
        let mut readers: Vec<(&str, Box<dyn Fn(&[u8]) -> R>)> = Vec::new();
        match ext {
            "stl" => {
                readers.push(("ours", Box::new(|b| ours(b, MeshFormat::Stl))));
                readers.push(("stl_io", Box::new(stl_io)));
            }
            "obj" => {
                readers.push(("ours", Box::new(|b| ours(b, MeshFormat::Obj))));
                readers.push(("tobj", Box::new(|b| tobj_(b, true, false))));
                if name.contains("variant") || name.contains("polygons") {
                    readers.push(("tobj(lines kept)", Box::new(|b| tobj_(b, false, false))));
                }
                if name == "sphere.obj" {
                    readers.push(("tobj(single_index)", Box::new(|b| tobj_(b, true, true))));
                }
            }
            "ply" => {
                readers.push(("ours", Box::new(|b| ours(b, MeshFormat::Ply))));
                readers.push(("ply-rs", Box::new(plyrs)));
            }
            _ => continue,
        }
        for (rname, f) in &readers {
            let mut times = Vec::new();
            let mut last = None;
            for _ in 0..reps {
                let t = Instant::now();
                let r = f(&bytes);
                times.push(t.elapsed().as_secs_f64() * 1e3);
                let slow = times[0] > 20_000.0;
                last = Some(r);
                if slow {
                    break;
                }
            }
            let mut s = times.clone();
            s.sort_by(|a, b| a.partial_cmp(b).unwrap());
            let med = s[s.len() / 2];
            let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
            let load1 = load.split_whitespace().next().unwrap_or("?");
            let body = match last.unwrap() {
                Ok(o) => format!("\"ok\":true,{}", stats(&o)),
                Err(e) => format!("\"ok\":false,\"err\":{:?}", e.chars().take(300).collect::<String>()),
            };
            println!(
                "{{\"file\":{name:?},\"bytes\":{},\"reader\":{rname:?},\"median_ms\":{med:.2},\"times_ms\":{times:.1?},\"load1\":{load1},{body}}}",
                bytes.len()
            );
        }
    }
}
