// satbake.native.chain: (being ported from numba)
#include "common.hpp"

NB_MODULE(chain, m) {
  satbake::bind_threads(m);
}
