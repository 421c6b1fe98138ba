"""How datasets/granite_labels/labels.json was made (see README.md): the rough hand positions
read off 4x zoomed, gridded views, then the line centre measured on perpendicular profiles."""
# ruff: noqa
R = {
 ("pi-test_tub_10_24-04-23",24): ((5,104,40,77), None),
 ("pi-test_tub_10_24-04-23",199): (None, (89,119,74,62)),
 ("pi-test_tub_10_24-04-23",375): ((2,88,25,60), (158,88,115,68)),
 ("pi-test_tub_10_24-04-23",551): ((2,87,40,65), (156,98,115,68)),
 ("pi-test_tub_10_24-04-23",726): ((3,108,60,70), (157,80,147,63)),
 ("pi-test_tub_10_24-04-23",902): ((2,87,60,63), (156,104,133,80)),
 ("pi-test_tub_10_24-04-23",1078): ((3,106,70,70), (157,87,150,65)),
 ("pi-test_tub_10_24-04-23",1253): ((2,89,50,63), (150,113,110,68)),
 ("pi-test_tub_10_24-04-23",1429): ((3,102,60,70), (156,96,133,75)),
 ("pi-test_tub_10_24-04-23",1605): ((2,96,40,68), (143,108,105,64)),
 ("pi-test_tub_10_24-04-23",1781): (None, (157,76,115,60)),
 ("smanhuang_tub_34_24-04-23",73): ((2,71,40,58), (157,89,128,72)),
 ("smanhuang_tub_34_24-04-23",179): ((2,74,18,63), (103,118,74,64)),
 ("smanhuang_tub_34_24-04-23",286): ((2,78,14,60), (126,117,95,76)),
 ("smanhuang_tub_34_24-04-23",393): ((3,77,40,62), (156,80,144,71)),
 ("smanhuang_tub_34_24-04-23",500): ((2,74,50,58), (118,118,95,65)),
 ("smanhuang_tub_34_24-04-23",607): ((19,110,15,66), None),
 ("smanhuang_tub_34_24-04-23",714): ((2,83,38,68), (156,71,120,60)),
 ("smanhuang_tub_34_24-04-23",821): (None, (130,117,120,75)),
 ("smanhuang_tub_34_24-04-23",928): ((46,118,75,70), (156,74,118,58)),
 ("smanhuang_tub_34_24-04-23",1035): ((75,118,74,82), (157,81,142,73)),
 ("smanhuang_tub_34_24-04-23",1142): (None, (127,118,137,65)),
 ("smanhuang_tub_35_24-04-23",40): ((5,74,48,57), (157,87,120,66)),
 ("smanhuang_tub_35_24-04-23",152): ((2,96,60,70), (154,96,140,70)),
 ("smanhuang_tub_35_24-04-23",264): ((2,89,55,63), (157,81,135,66)),
 ("smanhuang_tub_35_24-04-23",376): ((2,91,40,63), (156,103,115,70)),
 ("smanhuang_tub_35_24-04-23",489): ((33,118,36,62), None),
 ("smanhuang_tub_35_24-04-23",601): ((72,118,76,75), None),
 ("smanhuang_tub_35_24-04-23",713): (None, (157,77,110,62)),
 ("smanhuang_tub_35_24-04-23",826): ((42,118,85,70), (157,77,147,65)),
 ("smanhuang_tub_35_24-04-23",938): ((2,77,50,60), (157,88,140,72)),
 ("smanhuang_tub_35_24-04-23",1050): ((2,94,40,67), (148,116,105,62)),
 ("smanhuang_tub_35_24-04-23",1163): ((14,97,50,68), (156,93,125,72)),
}
import sys, json, cv2, numpy as np
from scipy.ndimage import map_coordinates
root='/work/shared/data/donkeycar_tub_indoor_granite/'
W,H=160,120
HALF=11.0
def centres(white, rough, HALF=11.0):
    xb,yb,xt,yt=rough
    p0=np.array([xb,yb],float); p1=np.array([xt,yt],float)
    L=np.linalg.norm(p1-p0); d=(p1-p0)/L; n=np.array([-d[1],d[0]])
    out=[]
    offs=np.arange(-HALF,HALF+0.01,0.25)
    for t in np.arange(0,L+0.01,1.0):
        c=p0+t*d
        pts=c[None,:]+offs[:,None]*n[None,:]
        inside=(pts[:,0]>=0.5)&(pts[:,0]<=W-1.5)&(pts[:,1]>=0)&(pts[:,1]<=H-1)
        if not inside.all(): continue   # profile cut by the image border
        p=map_coordinates(white.astype(float),[pts[:,1],pts[:,0]],order=1)
        k=int(np.argmax(p)); pk=p[k]
        if k==0 or k==len(p)-1: continue
        bg=max(p[:k].min(),p[k+1:].min())
        if pk-bg<15: continue
        hm=0.5*(pk+bg)
        i=k
        while i>0 and p[i]>=hm: i-=1
        j=k
        while j<len(p)-1 and p[j]>=hm: j+=1
        if p[i]>=hm or p[j]>=hm: continue
        ol=offs[i]+(hm-p[i])/(p[i+1]-p[i])*(offs[1]-offs[0])
        orr=offs[j-1]+(p[j-1]-hm)/(p[j-1]-p[j])*(offs[1]-offs[0])
        out.append(c+0.5*(ol+orr)*n)
    return np.array(out).reshape(-1,2)
def line2d(P):
    m=P.mean(0); u,s,vt=np.linalg.svd(P-m); d=vt[0]
    if d[1]>0: d=-d   # pointing up (y decreasing)
    return m,d
def robust(P):
    keep=np.ones(len(P),bool)
    for _ in range(6):
        m,d=line2d(P[keep]); nrm=np.array([-d[1],d[0]])
        r=(P-m)@nrm; mad=np.median(np.abs(r[keep]))+1e-6
        nk=np.abs(r)<=max(3*1.4826*mad,0.5)
        if (nk==keep).all(): break
        keep=nk
    return m,d,keep
def straight(P,tol=0.75):
    # P ordered from the near (bottom) end; shorten the far end until quadratic ~ line
    n=len(P)
    while n>=6:
        m,d,keep=robust(P[:n]); Q=P[:n][keep]
        nrm=np.array([-d[1],d[0]]); t=(Q-m)@d; r=(Q-m)@nrm
        q=np.polyfit(t,r,2); tt=np.linspace(t.min(),t.max(),20)
        if np.max(np.abs(np.polyval(q,tt)))<=tol and np.sqrt(np.mean(r**2))<=0.6:
            return Q,m,d,float(np.sqrt(np.mean(r**2))),t
        n-=1
    return None
out=[]
for (tub,i),(L,Rr) in R.items():
    im=cv2.imread(f'{root}{tub}/images/{i}_cam_image_array_.jpg')
    white=im.min(axis=2)
    e={"file":f"../../../shared/data/donkeycar_tub_indoor_granite/{tub}/images/{i}_cam_image_array_.jpg","width":W,"height":H}
    note=[]
    for side,r in (("left",L),("right",Rr)):
        if r is None: e[side]=None; note.append(f"{side}: none visible or measurable"); continue
        best=None
        for hw in (11.0, 8.0, 6.0):
            P=centres(white,r,hw)
            g=straight(P) if len(P)>=6 else None
            if g is not None and (best is None or len(g[0])>len(best[0])): best=g
        got=best
        if got is not None:
            # pass 2: the rough line re-centred on the pass-1 fit, over the rough rows
            Q,m,d,rms,t=got
            def at_y(y): return float(m[0]+(y-m[1])*d[0]/d[1])
            r2=(at_y(r[1]),r[1],at_y(r[3]),r[3])
            for hw in (11.0, 8.0, 6.0):
                P=centres(white,r2,hw)
                g=straight(P) if len(P)>=6 else None
                if g is not None and len(g[0])>len(got[0]): got=g
        if got is None: e[side]=None; note.append(f"{side}: FIT FAILED ({len(P)} profiles)"); continue
        Q,m,d,rms,t=got
        a=m+t.min()*d; b=m+t.max()*d
        bot,top=(a,b) if a[1]>b[1] else (b,a)
        e[side]=[round(float(bot[0]),2),round(float(bot[1]),2),round(float(top[0]),2),round(float(top[1]),2)]
        note.append(f"{side}: {len(Q)} profiles over y {top[1]:.0f}-{bot[1]:.0f}, rms {rms:.2f} px")
    e["notes"]="; ".join(note)
    out.append(e); print(tub[:12],i,e["left"],e["right"],"|",e["notes"])
json.dump({'format': 'kartvo-lane-labels/1', 'images': out}, open('labels.new.json', 'w'), indent=1)
