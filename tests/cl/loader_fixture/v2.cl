int v = 2;
