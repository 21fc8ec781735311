"""Reference numbers for src/report/tests.rs (flip_matches_reference_implementation).

Runs NVlabs' own LDR-FLIP (`pip install flip-evaluator numpy`, version 1.7 gave the numbers in the test) on
small synthetic float32 sRGB images built exactly as the Rust test builds them, and prints mean, max, the
pixel (0, 0) and the middle pixel (w / 2, h / 2) of each error map.
"""
import numpy as np, flip_evaluator as fl

def hashv(x, y, c, seed):
    h = ((x * 73856093) ^ (y * 19349663) ^ (c * 83492791) ^ (seed * 2654435761)) & 0xFFFFFFFF
    h = (h * 2246822519) & 0xFFFFFFFF
    h ^= h >> 13
    return (h >> 24) / 255.0

def img(w, h, f):
    a = np.zeros((h, w, 3), np.float64)
    for y in range(h):
        for x in range(w):
            for c in range(3):
                a[y, x, c] = f(x, y, c)
    return a.astype(np.float32)

cases = {
 "black_white": (img(16,16,lambda x,y,c:0.0), img(16,16,lambda x,y,c:1.0)),
 "gray_levels": (img(12,9,lambda x,y,c:64/255), img(12,9,lambda x,y,c:80/255)),
 "gradient_square": (img(23,17,lambda x,y,c:[x/22, y/16, 0.5][c]),
                     img(23,17,lambda x,y,c:(0.9 if c==0 else 0.1) if 6<=x<12 and 4<=y<10 else [x/22, y/16, 0.5][c])),
 "noise": (img(20,14,lambda x,y,c:hashv(x,y,c,1)), img(20,14,lambda x,y,c:hashv(x,y,c,2))),
 "noise_vs_blur": (img(31,25,lambda x,y,c:hashv(x,y,c,3)), img(31,25,lambda x,y,c:(hashv(x,y,c,3)+hashv(x+1,y,c,3))/2)),
 "checker_shift": (img(24,24,lambda x,y,c:1.0 if ((x//3)+(y//3))%2 else 0.0), img(24,24,lambda x,y,c:1.0 if (((x+1)//3)+(y//3))%2 else 0.0)),
 "column": (img(1,7,lambda x,y,c:y/6), img(1,7,lambda x,y,c:(6-y)/6)),
 "red_blue": (img(8,8,lambda x,y,c:[1.0,0.0,0.0][c]), img(8,8,lambda x,y,c:[0.0,0.0,1.0][c])),
}
for name,(r,t) in cases.items():
    m, mean, _ = fl.evaluate(r, t, 'LDR', applyMagma=False)
    m = m[:,:,0]
    print(f"{name}: mean={mean:.7f} max={m.max():.7f} px00={m[0,0]:.7f} pxmid={m[m.shape[0]//2, m.shape[1]//2]:.7f}")

# A larger case: smooth pattern with noise vs a shifted, darker version.
import math
def smooth(x, y, c, s):
    return min(1.0, max(0.0, 0.5 + 0.4 * math.sin(0.21 * x + 0.13 * y * (c + 1)) + 0.1 * (hashv(x, y, c, s) - 0.5)))
r = img(64, 48, lambda x, y, c: smooth(x, y, c, 5))
t = img(64, 48, lambda x, y, c: 0.8 * smooth(x + 1, y, c, 6))
m, mean, _ = fl.evaluate(r, t, 'LDR', applyMagma=False); m = m[:, :, 0]
print(f"large: mean={mean:.7f} max={m.max():.7f} px00={m[0,0]:.7f} pxmid={m[24,32]:.7f}")
