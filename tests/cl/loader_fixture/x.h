#include "y.h"
int x;
