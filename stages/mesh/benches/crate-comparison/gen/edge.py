import os
D = '/dev/shm/meshcmp_edge'; os.makedirs(D, exist_ok=True)
P = [(0,0,0),(1,0,0),(0,1,0),(0,0,1)]
T = [(0,2,1),(0,1,3),(0,3,2),(1,2,3)]
def fmt(x, negzero):
    return '-0' if (negzero and x == 0) else repr(float(x))
def ascii_stl(kw=str, name=' tet', negzero=False, nl='\n'):
    L = [kw('solid') + name]
    for k, t in enumerate(T):
        L += [kw('facet normal') + ' 0 0 0', kw('outer loop')]
        L += [kw('vertex') + ' ' + ' '.join(fmt(c, negzero and k % 2 == 1) for c in P[i]) for i in t]
        L += [kw('endloop'), kw('endfacet')]
    L.append(kw('endsolid') + name)
    return nl.join(L) + nl
def w(n, s):
    open(f'{D}/{n}', 'wb').write(s.encode() if isinstance(s, str) else s)
w('tet_upper_first.stl', ascii_stl(kw=str.upper))
w('tet_noname.stl', ascii_stl(name=''))
w('tet_negzero.stl', ascii_stl(negzero=True))
w('tet_crlf.stl', ascii_stl(nl='\r\n'))
vs = ['v %r %r %r' % tuple(map(float, p)) for p in P]
fs = ['f %d %d %d' % tuple(i + 1 for i in t) for t in T]
w('tet_polyline.obj', '\n'.join(vs + fs + ['l 1 2 3 4']) + '\n')
w('tet_inline_comment.obj', '\n'.join([v + ' # corner' for v in vs] + fs) + '\n')
w('tet_vertex_index.ply', '\n'.join(['ply', 'format ascii 1.0', 'element vertex 4', 'property float x', 'property float y', 'property float z',
  'element face 4', 'property list uchar int vertex_index', 'end_header'] + ['%r %r %r' % p for p in P] + ['3 %d %d %d' % t for t in T]) + '\n')
import struct
w('tet_big_endian.ply', ('\n'.join(['ply', 'format binary_big_endian 1.0', 'element vertex 4', 'property float x', 'property float y', 'property float z',
  'element face 4', 'property list uchar uint vertex_indices', 'end_header']) + '\n').encode()
  + b''.join(struct.pack('>3f', *p) for p in P) + b''.join(struct.pack('>B3I', 3, *t) for t in T))
w('tet_crlf_header.ply', ('\r\n'.join(['ply', 'format ascii 1.0', 'element vertex 4', 'property float x', 'property float y', 'property float z',
  'element face 4', 'property list uchar int vertex_indices', 'end_header'] + ['%r %r %r' % p for p in P] + ['3 %d %d %d' % t for t in T]) + '\r\n'))
print(os.listdir(D))
