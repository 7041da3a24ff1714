#!/usr/bin/env python3
"""Share of each saved ours-w/-TTT restoration outside F's bounding box (models/README.md, stop 22):
    .venv-torch/bin/python docs/eval/stop22/reach.py DIR   (DIR: an eval --save-meshes folder; needs numpy)"""
import numpy as np, struct, sys, glob, os
def stl(p):
    b=open(p,'rb').read()
    if b[:5]==b'solid' and b'facet' in b[:300]:
        v=[list(map(float,l.split()[1:4])) for l in b.decode().splitlines() if l.strip().startswith('vertex')]
        return np.array(v,dtype=np.float64).reshape(-1,3,3)
    n=struct.unpack('<I',b[80:84])[0]
    a=np.frombuffer(b[84:84+n*50],dtype=np.dtype([('n','<3f4'),('v','<9f4'),('a','<u2')]))
    return a['v'].reshape(-1,3,3).astype(np.float64)
def vol(t): return abs(np.einsum('ij,ij->i',t[:,0],np.cross(t[:,1],t[:,2])).sum()/6)
for d in sorted(glob.glob(sys.argv[1]+'/*')):
    fractured=stl(d+'/fractured.stl'); f=fractured.reshape(-1,3)
    lo,hi=f.min(0),f.max(0); L=(hi-lo).max()
    p=d+'/ours-w--TTT-restoration.stl'
    if not os.path.exists(p):
        print(os.path.basename(d), 'none'); continue
    t=stl(p); r=t.reshape(-1,3)
    reach=max((r.max(0)-hi).max(),(lo-r.min(0)).max(),0)/L
    # share of R vertices outside F's box
    outside=np.mean(np.any((r>hi+1e-3*L)|(r<lo-1e-3*L),axis=1))
    ratio=vol(t)/vol(fractured)
    print(os.path.basename(d), f'reach={reach:.3f}', f'out={outside:.2f}', f'R/F={ratio:.2f}')
