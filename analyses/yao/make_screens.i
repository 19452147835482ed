// Writes 2048 x 256 phase screens (YAO makes 16; curvature80.par reads the first) into
// the scratch directory YAO_RUN: YAO_SRC=... YAO_RUN=... yorick -batch make_screens.i
yao_src = get_env("YAO_SRC");
plug_dir, _(yao_src, plug_dir());
set_path, yao_src + ":" + get_path();
require, "yao.i";
create_phase_screens, 2048, 256, prefix=get_env("YAO_RUN") + "/screen";
quit;
