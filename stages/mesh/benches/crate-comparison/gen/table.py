import json
ref = json.load(open('trimesh_ref.json')); ref.update(json.load(open('trimesh_ref_edge.json')))
tet = dict(ok=True, tris=4, welded=4, volume=1/6, bounds=[[0,0,0],[1,1,1]])
r1 = [json.loads(l) for l in open('results.jsonl')]
r2 = {(r['file'], r['reader']): r for r in map(json.loads, open('results_run2.jsonl'))}
re = [json.loads(l) for l in open('results_edge.jsonl')]
def agree(r, ref):
    if not r['ok']: return 'fail: ' + r['err'][:70]
    bad = []
    if r['tris'] != ref['tris']: bad.append(f"tris {r['tris']}≠{ref['tris']}")
    if r['welded'] != ref['welded']: bad.append(f"welded verts {r['welded']}≠{ref['welded']}")
    rel = abs(r['volume'] - ref['volume']) / abs(ref['volume'])
    if rel > 1e-4: bad.append(f"volume {r['volume']:.4g} (rel {rel:.1e})")
    bd = max(abs(a - b) for x, y in zip(r['bounds'], ref['bounds']) for a, b in zip(x, y))
    if bd > 1e-5: bad.append(f'bounds off {bd:.2g}')
    return ('agree' if not bad else 'DISAGREE: ' + '; '.join(bad)) + f" (vol rel {rel:.0e}, bounds {bd:.0e})"
out = ['| file (MB) | reader | median ms run1 (run2) | verts / tris | vs trimesh |', '|---|---|---|---|---|']
for r in r1:
    f = r['file']; b = r2.get((f, r['reader']))
    rf = ref[f]
    vt = f"{r['verts']} / {r['tris']}" if r['ok'] else '—'
    out.append(f"| {f} ({r['bytes']/1e6:.1f}) | {r['reader']} | {r['median_ms']:.1f} ({b['median_ms']:.1f}) | {vt} | {agree(r, rf)} |")
out += ['', 'Edge cases (tetrahedron, 4 verts / 4 tris / volume 1/6; reference = trimesh, or the exact tetrahedron where trimesh failed):', '',
        '| file | reader | verts / tris | vs reference |', '|---|---|---|---|']
for r in re:
    rf = ref[r['file']]
    label = ''
    if not rf['ok']: label = ' [trimesh failed: ' + rf['err'][:40] + '; vs exact tet]'; rf = tet
    vt = f"{r['verts']} / {r['tris']}" if r['ok'] else '—'
    out.append(f"| {r['file']} | {r['reader']} | {vt} | {agree(r, rf)}{label} |")
open('table.md', 'w').write('\n'.join(out) + '\n'); print('\n'.join(out))
