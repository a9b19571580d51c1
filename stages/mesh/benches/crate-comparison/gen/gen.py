import numpy as np, trimesh, json, os, struct
D = '/dev/shm/meshcmp'
os.makedirs(D, exist_ok=True)
m = trimesh.creation.icosphere(subdivisions=7, radius=1.0)
V, F = np.asarray(m.vertices), np.asarray(m.faces)
print('ico', V.shape, F.shape)
def w(name, data):
    with open(f'{D}/{name}', 'wb') as f: f.write(data if isinstance(data, bytes) else data.encode())
w('sphere_bin.stl', trimesh.exchange.stl.export_stl(m))
a = trimesh.exchange.stl.export_stl_ascii(m)
w('sphere_ascii.stl', a)
m2 = m.copy(); m2.apply_translation([3.0, 0, 0])
b = trimesh.exchange.stl.export_stl_ascii(m2)
b = '\n'.join(l.upper() for l in b.split('\n'))  # all keywords (and exponent 'e'->'E') upper case
w('two_solids_ascii.stl', a.rstrip('\n') + '\n' + b)
w('sphere_ascii_utf16.stl', b'\xff\xfe' + a.encode('utf-16-le'))
obj = trimesh.exchange.obj.export_obj(m)
w('sphere.obj', obj)
w('sphere_utf16.obj', b'\xff\xfe' + obj.encode('utf-16-le'))
# OBJ variant: CRLF, negative indices, number forms, usemtl/o/g/s/l
def num(x, k):
    s = repr(float(x))
    r = k % 4
    if r == 1:
        if x == int(x): return ('+' if x >= 0 else '') + f'{int(x)}.'      # "+1." / "-1." / "+0."
        s = s.replace('0.', '.', 1) if abs(x) < 1 else s                     # ".5" / "-.5"
        return ('+' + s) if x >= 0 else s
    if r == 2: return f'{x:.17e}'                                            # 1.23e-03
    if r == 3: return repr(float(x)*1e3) + 'e-3'                                         # 123.4e-3 (may round!)
    return s
lines = ['# variant', 'mtllib none.mtl', 'o part_one', 'g group_a']
for i, p in enumerate(V):
    lines.append('v ' + ' '.join(num(c, 3*i + a) for a, c in enumerate(p)))
lines += ['usemtl mat_a', 's 1']
n = len(V); half = len(F)//2
for j, f in enumerate(F):
    if j == half:
        lines += ['o part_two', 'g group_b', 'usemtl mat_b', 's off', 'l 1 2 3']
    if j % 2: lines.append('f ' + ' '.join(str(int(i) - n) for i in f))   # negative (relative) indices
    else: lines.append('f ' + ' '.join(f'{int(i)+1}' for i in f))
lines.append('l 4 5')
w('sphere_variant_crlf.obj', '\r\n'.join(lines) + '\r\n')
# exact positions as the variant encodes them (for the 1e-3 form, python's own parse)
# PLY
w('sphere_ascii.ply', trimesh.exchange.ply.export_ply(m, encoding='ascii'))
w('sphere_bin.ply', trimesh.exchange.ply.export_ply(m, encoding='binary'))
E = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
hdr = ['ply', 'format ascii 1.0', 'comment made for meshcmp', 'obj_info icosphere subdiv 7',
       f'element vertex {n}', 'property double x', 'property double y', 'property double z',
       f'element face {len(F)}', 'property list uchar int vertex_indices',
       f'element edge {len(E)}', 'property int vertex1', 'property int vertex2', 'end_header']
body = [' '.join(repr(float(c)) for c in p) for p in V] + ['3 %d %d %d' % tuple(f) for f in F] + ['%d %d' % tuple(e) for e in E]
w('sphere_extra_ascii.ply', '\n'.join(hdr + body) + '\n')
hdrb = [h if not h.startswith('format') else 'format binary_little_endian 1.0' for h in hdr]
fb = np.zeros(len(F), dtype=[('n', 'u1'), ('i', '<i4', 3)]); fb['n'] = 3; fb['i'] = F
w('sphere_extra_bin.ply', ('\n'.join(hdrb) + '\n').encode() + V.astype('<f8').tobytes() + fb.tobytes() + E.astype('<i4').tobytes())
# small polygon file: a cube with quad faces + a closed pentagonal prism (pentagons)
cube_v = [(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)]
quads = [(0,1,3,2),(4,6,7,5),(0,4,5,1),(2,3,7,6),(0,2,6,4),(1,5,7,3)]
ang = np.linspace(0, 2*np.pi, 6)[:5]
pv = [(3+np.cos(t), np.sin(t), z) for z in (0, 1) for t in ang]
pent = [tuple(range(4, -1, -1)), tuple(range(5, 10))] + [(i, (i+1) % 5, (i+1) % 5 + 5, i+5) for i in range(5)]
ol = ['v %r %r %r' % tuple(map(float, p)) for p in cube_v + pv]
ol += ['f ' + ' '.join(str(i+1) for i in q) for q in quads]
ol += ['f ' + ' '.join(str(i+9) for i in q) for q in pent]
w('polygons.obj', '\n'.join(ol) + '\n')
print(sorted(os.listdir(D)))
