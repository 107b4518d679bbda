// satbake.native.diffuse: (being ported from numba)
#include "common.hpp"

NB_MODULE(diffuse, m) {
  satbake::bind_threads(m);
}
