import glob, os, sys, torch, re
def actors(w):
    d = os.path.join(w, "model", "simple_spread")
    return {os.path.basename(p): torch.load(p) for p in sorted(glob.glob(os.path.join(d, "*_10k_*")))}
a = actors("A")
for w in ("B", "C"):
    b = actors(w)
    same = list(a) == list(b) and all(torch.equal(a[n][k], b[n][k]) for n in a for k in a[n])
    lines = lambda f: re.findall(r"(global_step=\d+, SPS=\d+, eval_return=\S+|final_eval.*)", open(f).read())
    la = [re.sub(r"SPS=\d+", "", x) for x in lines("A.out")]
    lb = [re.sub(r"SPS=\d+", "", x) for x in lines(f"{w}.2.out")]
    print(w, "actors identical:", same, len(a), "files; eval lines identical:", la == lb, la[-1:], lb[-1:])
    print("  resumed from:", [l for l in open(f"{w}.2.out") if "resum" in l])
