// Times one YAO closed loop: yorick -batch time_loop.i curvature80.par [NITER]
// YAO_SRC: the directory with YAO's built plugin (yao.so) and its .i files;
// YAO_RUN: the directory holding the screens from make_screens.i. YAO writes its result
// files into the current directory: give each run that goes on at once its own.
yao_src = get_env("YAO_SRC");
plug_dir, _(yao_src, plug_dir());
set_path, yao_src + ":" + get_path();
YAO_RUNDIR = get_env("YAO_RUN") + "/";
func wall_s(void) { t = [0., 0., 0.]; timer, t; return t(3); }
t_start = wall_s();
require, "yao.i";
args = get_argv();
niter = 1000;
for (k = 1; k <= numberof(args); k++) {
  if (strpart(args(k), -3:0) == ".par") {
    parfile = args(k);
    if (k < numberof(args)) sread, args(k + 1), niter;
  }
}
aoread, parfile;
loop.niter = niter;
aoinit, disp=0, clean=1;
aoloop, disp=0;
t_loop = wall_s();
go, all=1;
t_end = wall_s();
write, format="TIMING setup_s=%.2f loop_s=%.3f iterations=%d it_per_s=%.2f grid=%d\n",
  t_loop - t_start, t_end - t_loop, loop.niter, loop.niter / (t_end - t_loop), sim._size;
write, format="TIMING strehl_%.2fum=%.4f\n", (*target.lambda)(1), strehl(1, 1);
quit;
