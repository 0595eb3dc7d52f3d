// raycheck export for POV-Ray 3.7 (generated: numbers and keywords only)
// render with +W40 +H30 -A (1 x 1 samples per pixel of 40 x 30)
#version 3.7;
global_settings { assumed_gamma 1.0 max_trace_level 7 adc_bailout 0.0039215686274509803 ambient_light rgb <1,0.90000000000000002,0.80000000000000004> }
background { rgb <0.050000000000000003,0.10000000000000001,0.20000000000000001> }
camera { perspective
  location <1.5,2,6>
  direction <-0.35005942871298629,-0.40840266683181736,-1.4002377148519451>
  right <1.5549617495197303,-0.15549617495197302,-0.34338738635227378>
  up <0.03874564217014638,1.1487610395617058,-0.3447417137480342>
}
// light 0
light_source { <5,8,6> color rgb <0.69999999999999996,0.69999999999999996,0.69999999999999996> }
// light 1
light_source { <-6,5,3> color rgb <0.29999999999999999,0.29999999999999999,0.34999999999999998> }
#declare RC_T0 = texture { pigment { rgbt <0.90000000000000002,0.20000000000000001,0.10000000000000001,0> } finish { ambient 0.10000000000000001 diffuse 0.69999999999999996 brilliance 1 phong 0.40000000000000002 phong_size 30 specular 0 reflection 0 } }
#declare RC_T1 = texture { pigment { rgbt <1,1,1,0> } finish { ambient 0 diffuse 0 brilliance 1 phong 0 phong_size 40 specular 0 reflection 0.84999999999999998 } }
#declare RC_T2 = texture { pigment { rgbt <1,1,1,0.90000000000000002> } finish { ambient 0 diffuse 0.10000000000000001 brilliance 1 phong 0.80000000000000004 phong_size 200 specular 0 reflection 0 } }
// object 0
#declare RC_O0 = difference {
  box { <-1,-1,-1>, <1,1,1>
    texture { RC_T0 }
  }
  union {
    cylinder { <0,0,0>, <0,0,1>, 1
      texture { RC_T1 }
      matrix <0.5,0,0,0,0.5,0,0,0,3,0,0,-1.5>
    }
    sphere { <0,0,0>, 1
      texture { RC_T1 }
      matrix <1.3,0,0,0,1.3,0,0,0,1.3,0,0,0>
    }
  }
  mesh {
    triangle { <-0.80000000000000004,-0.5,0.5>, <0,1,0>, <0.80000000000000004,-0.5,0.5> }
    triangle { <0.80000000000000004,-0.5,0.5>, <0,1,0>, <0,-0.5,-0.90000000000000002> }
    triangle { <0,-0.5,-0.90000000000000002>, <0,1,0>, <-0.80000000000000004,-0.5,0.5> }
    triangle { <-0.80000000000000004,-0.5,0.5>, <0.80000000000000004,-0.5,0.5>, <0,-0.5,-0.90000000000000002> }
    inside_vector <0.27182818284590449,0.57721566490153287,0.77007251199604065>
    texture { RC_T0 }
    matrix <0.5,0,0,0,0.5,0,0,0,0.5,0,1,0>
  }
  matrix <0.47631397208144133,0,-0.27499999999999997,0,0.55000000000000004,0,0.27499999999999997,0,0.47631397208144133,-0.90000000000000002,0.10000000000000001,0.59999999999999998>
};
// object 1
#declare RC_O1 = intersection {
  sphere { <0,0,0>, 1
    texture { RC_T2 }
    matrix <1,0,0,0,1,0,0,0,1,0,0,-0.69999999999999996>
  }
  sphere { <0,0,0>, 1
    texture { RC_T2 }
    matrix <1,0,0,0,1,0,0,0,1,0,0,0.69999999999999996>
  }
  matrix <1,0,0,0,1,0,0,0,1,0.90000000000000002,0.55000000000000004,1.6000000000000001>
  interior { ior 1.5 }
};
// object 2
#declare RC_O2 = union {
  union {
    triangle { <-0.80000000000000004,-0.5,0.5>, <0,1,0>, <0.80000000000000004,-0.5,0.5> }
    triangle { <0.80000000000000004,-0.5,0.5>, <0,1,0>, <0,-0.5,-0.90000000000000002> }
    triangle { <0,-0.5,-0.90000000000000002>, <0,1,0>, <-0.80000000000000004,-0.5,0.5> }
    triangle { <-0.80000000000000004,-0.5,0.5>, <0.80000000000000004,-0.5,0.5>, <0,-0.5,-0.90000000000000002> }
    texture { RC_T2 }
  }
  box { <-1,-1,-1>, <1,1,1>
    texture { RC_T0 }
    matrix <1,0,0,0,1,0,0,0,1,3,0,0>
  }
  interior { ior 1.5 }
};
object { RC_O0 }  // object 0
object { RC_O1 no_shadow }  // object 1
object { RC_O2 no_shadow }  // object 2
// opaque twins: transparent objects cast black shadows (render.transparent_shadows false)
// object 1 (bare geometry)
#declare RC_G1 = intersection {
  sphere { <0,0,0>, 1
    matrix <1,0,0,0,1,0,0,0,1,0,0,-0.69999999999999996>
  }
  sphere { <0,0,0>, 1
    matrix <1,0,0,0,1,0,0,0,1,0,0,0.69999999999999996>
  }
  matrix <1,0,0,0,1,0,0,0,1,0.90000000000000002,0.55000000000000004,1.6000000000000001>
};
object { RC_G1 texture { pigment { rgb 0 } } no_image no_reflection }  // shadow twin of object 1
// object 2 (bare geometry)
#declare RC_G2 = union {
  union {
    triangle { <-0.80000000000000004,-0.5,0.5>, <0,1,0>, <0.80000000000000004,-0.5,0.5> }
    triangle { <0.80000000000000004,-0.5,0.5>, <0,1,0>, <0,-0.5,-0.90000000000000002> }
    triangle { <0,-0.5,-0.90000000000000002>, <0,1,0>, <-0.80000000000000004,-0.5,0.5> }
    triangle { <-0.80000000000000004,-0.5,0.5>, <0.80000000000000004,-0.5,0.5>, <0,-0.5,-0.90000000000000002> }
  }
  box { <-1,-1,-1>, <1,1,1>
    matrix <1,0,0,0,1,0,0,0,1,3,0,0>
  }
};
object { RC_G2 texture { pigment { rgb 0 } } no_image no_reflection }  // shadow twin of object 2
