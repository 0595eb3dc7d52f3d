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
// object 0
#declare RC_O0 = plane { <0,1,0>, 0
  texture { RC_T0 }
  matrix <1,0,0,0,1,0,0,0,1,0,-1,0>
};
// object 1
#declare RC_O1 = sphere { <0,0,0>, 1
  texture { RC_T0 }
  matrix <0.4068988406746869,0.23492315519647708,-0.17101007166283436,-0.39687264947689416,0.79430770733344702,0.14685832004988134,0.18926115318489622,0.0090141556181486237,0.46270828919916168,-2,0.40000000000000002,-0.5>
};
// object 2
#declare RC_O2 = box { <-1,-1,-1>, <1,1,1>
  texture { RC_T1 }
  matrix <1,0,0.29999999999999999,0.20000000000000001,1,0,0,0.10000000000000001,1,0.5,0,-1>
};
// object 3
#declare RC_O3 = cone { <0,0,0>, 1, <0,0,1>, 0.25
  texture { RC_T0 }
  matrix <1,0,0,0,0,-1,0,1,0,1.2,-0.5,-0.80000000000000004>
};
// object 4
#declare RC_O4 = cone { <0,0,0>, 1, <0,0,1>, 0 open
  texture { RC_T0 }
};
// object 5
#declare RC_O5 = cylinder { <0,0,0>, <0,0,1>, 1
  texture { RC_T0 }
  matrix <0.001,0,0,0,0.001,0,0,0,0.001,0,0,0>
};
// object 6
#declare RC_O6 = torus { 0.59999999999999998, 0.20000000000000001 sturm
  texture { RC_T0 }
  matrix <0.93969262078590843,0.34202014332566871,0,-0.11697777844051101,0.32139380484326974,0.93969262078590832,0.32139380484326963,-0.88302222155948895,0.34202014332566882,2.7000000000000002,0.34999999999999998,0.29999999999999999>
};
// object 7
#declare RC_O7 = union {
  triangle { <-0.80000000000000004,-0.5,2.5>, <0,1,2>, <0.80000000000000004,-0.5,2.5> }
  triangle { <0.80000000000000004,-0.5,2.5>, <0,1,2>, <0,-0.5,1.1000000000000001> }
  triangle { <0,-0.5,1.1000000000000001>, <0,1,2>, <-0.80000000000000004,-0.5,2.5> }
  triangle { <-0.80000000000000004,-0.5,2.5>, <0.80000000000000004,-0.5,2.5>, <0,-0.5,1.1000000000000001> }
  texture { RC_T0 }
};
// object 8
#declare RC_O8 = triangle { <0,0,0>, <0,9.9999999999999995e-21,1>, <1,0,0>
  texture { RC_T0 }
};
object { RC_O0 }  // object 0
object { RC_O1 }  // object 1
object { RC_O2 }  // object 2
object { RC_O3 }  // object 3
object { RC_O4 }  // object 4
object { RC_O5 }  // object 5
object { RC_O6 }  // object 6
object { RC_O7 }  // object 7
object { RC_O8 }  // object 8
