import trimesh, numpy as np, json, os, sys, time
D = sys.argv[1] if len(sys.argv) > 1 else '/dev/shm/meshcmp'
out = {}
for name in sorted(os.listdir(D)):
    p = f'{D}/{name}'
    t = time.perf_counter()
    try:
        m = trimesh.load(p, force='mesh')
        dt = time.perf_counter() - t
        V = np.asarray(m.vertices, dtype=np.float64); F = np.asarray(m.faces)
        if len(F) == 0: raise ValueError('no faces')
        a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
        vol = float(np.einsum('ij,ij->i', a, np.cross(b, c)).sum() / 6.0)
        Vz = V + 0.0
        out[name] = dict(ok=True, tris=int(len(F)), verts=int(len(V)), welded=int(len(np.unique(Vz, axis=0))),
                         volume=vol, bounds=[V.min(0).tolist(), V.max(0).tolist()], secs=dt)
    except Exception as e:
        out[name] = dict(ok=False, err=f'{type(e).__name__}: {e}'[:200], secs=time.perf_counter() - t)
    print(name, {k: v for k, v in out[name].items() if k != 'bounds'}, flush=True)
json.dump(out, open(sys.argv[2] if len(sys.argv) > 2 else 'trimesh_ref.json', 'w'), indent=1)
