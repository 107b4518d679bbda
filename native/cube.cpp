// satbake.native.cube: (being ported from numba)
#include "common.hpp"

NB_MODULE(cube, m) {
  satbake::bind_threads(m);
}
