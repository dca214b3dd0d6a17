import sys, numpy as np
b = np.load(sys.argv[1]); 
for f in sys.argv[2:]:
    a = np.load(f); d = 100*(a[:,0]-b[:,0]); n=len(d)
    q = np.argsort(np.load(sys.argv[1])[:,1])  # not quality; skip
    print(f"{f.split('/')[-1]:70s} d={d.mean():+.2f} +- {1.96*d.std(ddof=1)/np.sqrt(n):.2f}  rmse_last {np.nanmean(a[:,2]):.4f}")
