
(function(){
'use strict';
var $=function(s,r){return (r||document).querySelector(s)};
var $$=function(s,r){return Array.prototype.slice.call((r||document).querySelectorAll(s))};
var table=$('#summary'), tbody=table&&table.tBodies[0];
var q=$('#q'), st=$('#status'), shown=$('#shown');
var sortCol=-1, sortDir=1;
function cellKey(row,col,type){
  var c=row.cells[col]; if(!c) return '';
  if(type==='text') return (c.getAttribute('data-sort')||c.textContent).toLowerCase();
  var v=parseFloat(c.getAttribute('data-val')); if(isNaN(v)) v=Infinity;
  if(type==='num') return [v];
  var r=parseFloat(c.getAttribute('data-rank')); if(isNaN(r)) r=9;
  return [r,v];
}
function cmp(a,b){
  if(typeof a==='string') return a<b?-1:a>b?1:0;
  for(var i=0;i<a.length;i++){ if(a[i]<b[i]) return -1; if(a[i]>b[i]) return 1; }
  return 0;
}
function sortBy(col,dir){
  if(!tbody) return;
  var ths=table.tHead.rows[0].cells, th=ths[col]; if(!th) return;
  var type=th.getAttribute('data-type')||'text';
  var rows=Array.prototype.slice.call(tbody.rows);
  rows.sort(function(a,b){
    var ka=cellKey(a,col,type), kb=cellKey(b,col,type);
    // unknown values stay last in both directions
    if(type!=='text'){var ia=ka[ka.length-1]===Infinity&&(type==='num'||ka[0]>=3),
      ib=kb[kb.length-1]===Infinity&&(type==='num'||kb[0]>=3); if(ia!==ib) return ia?1:-1;}
    return cmp(ka,kb)*dir || (+a.getAttribute('data-order'))-(+b.getAttribute('data-order'));
  });
  rows.forEach(function(r){tbody.appendChild(r)});
  for(var i=0;i<ths.length;i++) ths[i].setAttribute('aria-sort', i===col?(dir>0?'ascending':'descending'):'none');
  sortCol=col; sortDir=dir; save();
}
if(table){
  $$('thead th',table).forEach(function(th,i){
    var b=$('button',th); if(!b) return;
    b.addEventListener('click',function(){ sortBy(i, sortCol===i ? -sortDir : 1); });
  });
}
// Gate columns are folded per reference by default; a checkbox per reference shows them.
if(table){
  table.classList.remove('all-cols');
  $$('input.cols').forEach(function(cb){
    cb.addEventListener('change',function(){ table.classList.toggle('show-'+cb.getAttribute('data-ref'), cb.checked); });
  });
}
function matches(el,want){
  if(want==='all') return true;
  var flags=(el.getAttribute('data-flags')||'').split(' ');
  return flags.indexOf(want)>=0;
}
function applyFilter(){
  var text=(q&&q.value||'').trim().toLowerCase(), want=st?st.value:'all';
  var vis={}, n=0, m=0;
  $$('#summary tbody tr, section.scene').forEach(function(el){
    var i=el.getAttribute('data-scene');
    if(!(i in vis)){
      var ok=(!text||(el.getAttribute('data-search')||'').indexOf(text)>=0)&&matches(el,want);
      vis[i]=ok; m++; if(ok) n++;
    }
  });
  $$('[data-scene]').forEach(function(el){ el.hidden=!vis[el.getAttribute('data-scene')]; });
  if(shown) shown.textContent='showing '+n+' of '+m+' scenes';
  document.body.setAttribute('data-shown', n);
  save();
}
var restoring=false;
function save(){
  if(restoring||!history.replaceState) return;
  var p=[];
  if(q&&q.value) p.push('q='+encodeURIComponent(q.value));
  if(st&&st.value!=='all') p.push('status='+encodeURIComponent(st.value));
  if(sortCol>=0) p.push('sort='+sortCol+'&dir='+(sortDir>0?'asc':'desc'));
  var h=p.length?'#'+p.join('&'):'';
  if(h||location.hash.indexOf('=')>=0) history.replaceState(null,'',location.pathname+location.search+h);
}
function restore(){
  var h=location.hash.slice(1); if(h.indexOf('=')<0) return;
  restoring=true;
  h.split('&').forEach(function(kv){
    var i=kv.indexOf('='), k=kv.slice(0,i), v=decodeURIComponent(kv.slice(i+1));
    if(k==='q'&&q) q.value=v;
    if(k==='status'&&st&&$('option[value="'+v.replace(/[^a-z]/g,'')+'"]',st)) st.value=v;
  });
  var m=/(?:^|&)sort=(\d+)/.exec(h), d=/(?:^|&)dir=desc/.test(h)?-1:1;
  if(m) sortBy(+m[1],d);
  restoring=false;
}
if(q) q.addEventListener('input',applyFilter);
if(st) st.addEventListener('change',applyFilter);
var zoom=$('#zoom'); if(zoom) zoom.addEventListener('change',function(){document.body.style.setProperty('--zoom',zoom.value)});
var px=$('#pixelated'); if(px) px.addEventListener('change',function(){document.body.classList.toggle('pixelated',px.checked)});
// hover, focus or click a reference image: show ours in its place
$$('figure.swap').forEach(function(fig){
  var img=$('img',fig), ours=document.getElementById(img.getAttribute('data-swap'));
  if(!ours) return;
  var orig=img.src, label=img.getAttribute('data-label'), cur=$('.cur',fig), pinned=false;
  function show(o){
    img.src=o?ours.src:orig; fig.classList.toggle('swapped',o);
    if(cur) cur.textContent=o?('ours (in place of '+label+')'):label;
  }
  fig.addEventListener('mouseenter',function(){show(true)});
  fig.addEventListener('mouseleave',function(){if(!pinned) show(false)});
  fig.addEventListener('focus',function(){show(true)});
  fig.addEventListener('blur',function(){pinned=false;fig.classList.remove('pinned');show(false)});
  fig.addEventListener('click',function(){pinned=!pinned;fig.classList.toggle('pinned',pinned);show(pinned)});
  fig.addEventListener('keydown',function(e){if(e.key===' '||e.key==='Enter'){e.preventDefault();
    pinned=!pinned;fig.classList.toggle('pinned',pinned);show(pinned);}});
});
// live difference: pixels of ours and a reference that differ by more than a threshold
function liveDiff(fig){
  var a=document.getElementById(fig.getAttribute('data-a')), b=document.getElementById(fig.getAttribute('data-b'));
  var cv=$('canvas',fig), range=$('input',fig), thr=$('.thr',fig), res=$('.res',fig);
  if(!a||!b||!cv||!range||!res) return;
  var ia=new Image(), ib=new Image(), n=0, da=null, db=null, w=0, h=0;
  function fail(msg){res.textContent=msg; fig.setAttribute('data-over','error');}
  function ready(){
    if(++n<2) return;
    w=ia.naturalWidth; h=ia.naturalHeight;
    if(!w||w!==ib.naturalWidth||h!==ib.naturalHeight){
      fail('cannot compare: the sizes differ ('+w+'×'+h+' and '+ib.naturalWidth+'×'+ib.naturalHeight+')'); return;}
    try{
      var c=document.createElement('canvas'); c.width=w; c.height=h; var x=c.getContext('2d');
      x.drawImage(ia,0,0); da=x.getImageData(0,0,w,h).data;
      x.clearRect(0,0,w,h); x.drawImage(ib,0,0); db=x.getImageData(0,0,w,h).data;
    }catch(e){fail('this browser does not let the page read the pixels'); return;}
    cv.width=w; cv.height=h; draw();
  }
  function draw(){
    var t=+range.value, ctx=cv.getContext('2d'), out=ctx.createImageData(w,h), o=out.data, over=0, mx=0;
    if(thr) thr.textContent=t;
    for(var i=0;i<da.length;i+=4){
      var d=Math.max(Math.abs(da[i]-db[i]),Math.abs(da[i+1]-db[i+1]),Math.abs(da[i+2]-db[i+2]),Math.abs(da[i+3]-db[i+3]));
      if(d>mx) mx=d;
      if(d>t){over++; o[i]=255; o[i+1]=0; o[i+2]=255;}
      else{var g=(da[i]*0.3+da[i+1]*0.59+da[i+2]*0.11)*0.45; o[i]=o[i+1]=o[i+2]=g;}
      o[i+3]=255;
    }
    ctx.putImageData(out,0,0);
    var pct=100*over/(w*h);
    res.textContent=over+' of '+(w*h)+' pixels over ('+(over&&pct<0.1?pct.toPrecision(2):pct.toFixed(1))+
      '%), max difference '+mx+'/255';
    fig.setAttribute('data-over',over); fig.setAttribute('data-max',mx);
  }
  ia.onload=ib.onload=ready;
  ia.onerror=ib.onerror=function(){fail('an image could not be decoded')};
  ia.src=a.getAttribute('src'); ib.src=b.getAttribute('src');  // read before any hover-swap
  range.addEventListener('input',function(){if(da) draw();});
}
$$('figure.live').forEach(liveDiff);
restore(); applyFilter();
document.documentElement.setAttribute('data-js','ready');
// self-check: every image decoded?
window.addEventListener('load',function(){
  var imgs=document.images, ok=0;
  for(var i=0;i<imgs.length;i++){
    var good=imgs[i].complete&&imgs[i].naturalWidth>0;
    imgs[i].setAttribute('data-loaded',good?'1':'0'); if(good) ok++;
  }
  document.body.setAttribute('data-images-loaded',ok);
  document.body.setAttribute('data-images-total',imgs.length);
  if(ok<imgs.length){var w=$('#imgwarn'); if(w){w.hidden=false;
    w.textContent=(imgs.length-ok)+' of '+imgs.length+' images could not be decoded by this browser.';}}
});
})();
