// satbake.native.sh: (being ported from numba)
#include "common.hpp"

NB_MODULE(sh, m) {
  satbake::bind_threads(m);
}
